//! The detector backends behind one trait, and what they receive and return.

use crate::objects::Features;
use crate::region::Region;
use deocclude::Result;
use deocclude::raster::HeightMap;
use image::RgbImage;

/// One patch as a backend sees it.
#[derive(Debug)]
pub struct PatchInput<'a> {
    pub id: &'a str,
    /// Index in the scene manifest's patch list.
    pub index: usize,
    /// Metres per pixel.
    pub gsd: f64,
    pub color: &'a RgbImage,
    /// Scene-frame Z, NaN = no surface.
    pub height: &'a HeightMap,
    /// Ground estimate (grey-scale opening of `height`), NaN where unknown.
    pub ground: &'a HeightMap,
}

/// One occluder found in one patch, in that patch's pixels.
#[derive(Debug, Clone)]
pub struct Detection {
    pub class: String,
    pub score: f32,
    pub region: Region,
}

/// A detection with what a backend knows about it beyond class and score: the measured
/// features and whether it is removed (an occluder) or kept (a building, a tree).
#[derive(Debug, Clone)]
pub struct Found {
    pub det: Detection,
    pub features: Option<Features>,
    /// False for objects that stay in the map (kept: never masked, and no other mask
    /// grows into them).
    pub remove: bool,
}

/// A source of occluder detections.
pub trait Backend: Send + Sync {
    fn name(&self) -> &'static str;
    fn detect(&self, patch: &PatchInput<'_>) -> Result<Vec<Detection>>;
    /// Every object found, removed or kept; by default the detections, all removed.
    fn find(&self, patch: &PatchInput<'_>) -> Result<Vec<Found>> {
        Ok(self
            .detect(patch)?
            .into_iter()
            .map(|det| Found {
                det,
                features: None,
                remove: true,
            })
            .collect())
    }
}
