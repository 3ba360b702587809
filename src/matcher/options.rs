//! Options of the per-pair matcher and the searches they switch.
//!
//! Decided (each with its reason; measurements in the decision files):
//! - **Rotation search**: XFeat is not rotation invariant (beyond about ±45° dense
//!   matching collapses), so B's network image is searched in 45° steps
//!   ([`RotationMode::Search`]): the unrotated full-size match first, settled when
//!   clear ([`identity_is_clear`]); else eight orientations scored on small images
//!   ([`PipelineOptions::scoring_image_size`]); a rotation replaces the identity only
//!   with more full-size coarse matches. The image is rotated, not the feature map
//!   (the network never saw interpolated descriptors); file names and metadata are
//!   never used to guess a rotation. See docs/decisions/100-rotation-search.md.
//! - **Scale search**: XFeat is not scale invariant and aerial images see facades
//!   1.5–4 times coarser than ground images, so a pair that is not clear is also
//!   matched with A and then B magnified [`SCALE_SEARCH_UPSCALE`] times, decided at
//!   full size by [`crate::matcher::scoring::geometric_score`] (the mutual-match count
//!   cannot tell a wrong scale apart), and skipped when a rotation made the match
//!   clear. See docs/decisions/101-scale-search.md.
use crate::matcher::coarse::CoarseOptions;
use crate::matcher::error::PipelineError;
use crate::matcher::fine::FineOptions;

/// Orientations searched: `k·45°`, k = 0..7.
pub const ORIENTATIONS: u8 = 8;

/// Longest side of the images the orientation search scores on, by default.
pub const DEFAULT_SCORING_IMAGE_SIZE: u32 = 256;

/// Default of [`PipelineOptions::identity_accept_fraction`].
pub const DEFAULT_IDENTITY_ACCEPT_FRACTION: f64 = 0.1;

/// Magnification of the image of coarser ground resolution in the scale search.
pub const SCALE_SEARCH_UPSCALE: u32 = 2;

/// Whether to search the relative scale of the pair (see the module docs and docs/decisions/101-scale-search.md); also
/// `--scale` (the variant docs are its help).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ScaleMode {
    /// Also try A and B each at twice the size (aerial against ground), match at the best.
    Search,
    /// Match both at --max_image_size.
    None,
}

/// Whether to search B's in-plane rotation; also `--rotation` (the variant docs are
/// its help).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RotationMode {
    /// Try B at 8 orientations (45° steps) at a coarse size, match at the best.
    Search,
    /// Match the images as they are.
    None,
}

/// Options of the per-pair pipeline.
#[derive(Clone, Debug, PartialEq)]
pub struct PipelineOptions {
    /// Longest side of the network input (never upscaled). Default 1440 (paper).
    pub max_image_size: u32,
    /// Longest side of the images the orientation search scores on.
    pub scoring_image_size: u32,
    /// The identity is kept without searching when the full-size coarse match of the
    /// unrotated images has at least this fraction of the smaller grid's cells as
    /// mutual matches (a value above 1 always searches).
    pub identity_accept_fraction: f64,
    pub rotation: RotationMode,
    pub scale: ScaleMode,
    pub coarse: CoarseOptions,
    pub fine: FineOptions,
}

impl PipelineOptions {
    /// Defaults for a given `max_image_size`: scoring at half of it (at least 256 px,
    /// at most `max_image_size`), rotation search on, default coarse and fine options.
    pub fn with_max_image_size(max_image_size: u32) -> Self {
        Self {
            max_image_size,
            scoring_image_size: default_scoring_size(max_image_size),
            identity_accept_fraction: DEFAULT_IDENTITY_ACCEPT_FRACTION,
            rotation: RotationMode::Search,
            scale: ScaleMode::Search,
            coarse: CoarseOptions::default(),
            fine: FineOptions::default(),
        }
    }
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self::with_max_image_size(1440)
    }
}

/// [`DEFAULT_SCORING_IMAGE_SIZE`], at most `max_image_size`.
pub fn default_scoring_size(max_image_size: u32) -> u32 {
    DEFAULT_SCORING_IMAGE_SIZE.min(max_image_size)
}

/// Whether `mutual_matches` coarse matches of the unrotated pair, on grids whose
/// smaller one has `cells` cells, settle the orientation without a search.
pub fn identity_is_clear(mutual_matches: usize, cells: usize, options: &PipelineOptions) -> bool {
    cells > 0 && mutual_matches as f64 >= options.identity_accept_fraction * cells as f64
}

impl PipelineOptions {
    /// Checks the options (as COLMAP's `Options::Check`): a network size of at least
    /// 32 px and a non-negative identity fraction.
    pub fn check(&self) -> Result<(), PipelineError> {
        if self.max_image_size < 32 {
            return Err(PipelineError::InvalidOption {
                name: "max_image_size",
                value: self.max_image_size.to_string(),
            });
        }
        if !(self.identity_accept_fraction >= 0.0) {
            return Err(PipelineError::InvalidOption {
                name: "identity_accept_fraction",
                value: self.identity_accept_fraction.to_string(),
            });
        }
        Ok(())
    }
}
