//! Pictures drawn without a plotting library: [`raster::Canvas`] is an RGB raster with
//! lines, markers and rectangles, saved as PNG through the `image` crate. The demo's
//! figures and Markdown report (`demo::figures`, `demo::report`) draw
//! with it; this layer knows nothing of the demo.
//!
//! Coordinates are pixels with the origin at the top-left corner of the first pixel
//! (a pixel `(x, y)` covers `[x, x + 1) x [y, y + 1)`); shapes are clipped to the canvas.
pub mod raster;
