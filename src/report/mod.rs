//! Reports drawn without a plotting library: [`raster::Canvas`] is an RGB raster with
//! lines, markers and rectangles, saved as PNG through the `image` crate;
//! [`demo_figures`] draws the demo's match and camera-centre pictures with it, and
//! [`demo_report`] writes the demo's comparison table and Markdown report.
//!
//! Coordinates are pixels with the origin at the top-left corner of the first pixel
//! (a pixel `(x, y)` covers `[x, x + 1) x [y, y + 1)`); shapes are clipped to the canvas.
pub mod demo_figures;
pub mod demo_report;
pub mod raster;
