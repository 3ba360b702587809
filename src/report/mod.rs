//! Small report pictures drawn without a plotting library: [`raster::Canvas`] is an
//! RGB raster with lines, markers and rectangles, saved as PNG through the `image`
//! crate. Used by `tiepoint demo` for the match and camera-centre pictures.
//!
//! Coordinates are pixels with the origin at the top-left corner of the first pixel
//! (a pixel `(x, y)` covers `[x, x + 1) x [y, y + 1)`); shapes are clipped to the canvas.
pub mod raster;
