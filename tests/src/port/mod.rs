//! The procedural demo port: a textured 2.5D photogrammetry-like mesh of a quay with
//! parked cars, containers and a berthed vessel, plus its exact ground truth.
//!
//! # What is generated
//! Scene frame: metres, x east, y north, Z up; the scene covers `[0, W] × [0, H]` and its
//! world position is [`PortParams::origin`] (written as the GLB root translation). Water
//! (z = 0) lies south of a straight quay edge at `y = quay_edge_y`; the quay (≈ 2.5 m,
//! with a gentle drainage slope) carries an apron, a road with lane markings, parking bays
//! and a container yard. Occluders are prisms made of convex parts ([`Occluder`]).
//!
//! The mesh is ONE regular grid heightfield (cell [`PortParams::cell`], each cell split
//! along its south-west → north-east diagonal) draped over everything, as a DSM mesh is:
//! every vertex takes the true surface height at its own position, so each vertical wall
//! (occluder sides, the quay face) becomes a ramp one cell wide that straddles the true
//! edge. The clean mesh is the same grid without occluders. Both share one texture atlas
//! layout ([`atlas`]); the occluded texture adds the occluders' colors and their cast sun
//! shadows, the clean one has neither.
//!
//! # Ground truth (all in [`PortModel`], reconstructable from `port.json`)
//! - occluder mask: inside any occluder footprint polygon ([`PortModel::is_occluder`]);
//! - shadow mask: outside every footprint, and the ray from the clean ground point towards
//!   the sun passes through an occluder prism ([`PortModel::is_shadow`]);
//! - clean height: the piecewise-linear clean grid ([`PortScene::clean_height`]), which is
//!   exactly what rendering `port-clean.glb` gives; clean color: render `port-clean.glb`.
//!
//! Sun convention: azimuth in degrees clockwise from north (+y) towards east (+x) of the
//! direction *to* the sun, elevation above the horizon; shadows fall towards azimuth+180°
//! with length `height / tan(elevation)`.

pub mod atlas;
pub mod geom;
mod layout;
mod mesh;
mod paint;
pub mod truth;

use crate::port::geom::P2;
use deocclude::mesh::Mesh;
use deocclude::raster::HeightMap;
use deocclude::{Error, Result};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub use atlas::{Atlas, Chart};
pub use paint::texel_colors;
pub use truth::{TruthLayers, TruthSummary, layers_at, masks_at, write_truth_masks};

/// Version of the generator, recorded in `port.json`.
pub const GENERATOR_VERSION: &str = env!("CARGO_PKG_VERSION");

/// Named parameter sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Preset {
    /// ~60 × 40 m, one small vessel: for the test suite (well under a second).
    Test,
    /// ~150 × 100 m, the `make demo` scene.
    Demo,
    /// 400 × 300 m by default (any `--size`), for benchmarks.
    Bench,
    /// ~160 × 110 m, a second port with another layout (yard west, parking east, the sun
    /// from the south-west), seed 2 by default.
    Port2,
    /// ~76 × 60 m holding one of every hard case (a vessel flush against the quay, a boat
    /// at a pier, trucks at a loading dock, container shadows across lane lines): for the
    /// per-class quality test.
    Quality,
}

impl Preset {
    pub fn as_str(self) -> &'static str {
        match self {
            Preset::Test => "test",
            Preset::Demo => "demo",
            Preset::Bench => "bench",
            Preset::Port2 => "port2",
            Preset::Quality => "quality",
        }
    }

    /// Whether the scene has the hard cases of issue 16: vessels berthed flush (their
    /// hull overhanging the quay edge), a boat at a pier, trucks at a loading dock against
    /// a warehouse, lane lines in the yard and crane rails on the apron. The `test` and
    /// `bench` presets keep the older, easier layout the other crates' tests measure.
    pub fn hard_cases(self) -> bool {
        matches!(self, Preset::Demo | Preset::Port2 | Preset::Quality)
    }

    /// Yard west and parking east instead of the other way round.
    pub fn mirrored(self) -> bool {
        matches!(self, Preset::Port2)
    }
}

/// The sun: azimuth clockwise from north of the direction to the sun, elevation above
/// the horizon, both in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sun {
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
}

impl Sun {
    /// Horizontal unit vector pointing to the sun (`[sin az, cos az]`).
    pub fn horizontal(&self) -> P2 {
        let a = self.azimuth_deg.to_radians();
        [a.sin(), a.cos()]
    }
    /// 3-D unit vector pointing to the sun.
    pub fn direction(&self) -> [f64; 3] {
        let (h, e) = (self.horizontal(), self.elevation_deg.to_radians());
        [h[0] * e.cos(), h[1] * e.cos(), e.sin()]
    }
    /// Length of the shadow of something `height` metres tall on flat ground.
    pub fn shadow_length(&self, height: f64) -> f64 {
        height / self.elevation_deg.to_radians().tan()
    }
    /// Where the shadow of a point `height` above the ground lands, relative to it.
    pub fn shadow_offset(&self, height: f64) -> P2 {
        let (h, l) = (self.horizontal(), self.shadow_length(height));
        [-h[0] * l, -h[1] * l]
    }
}

/// Everything that determines a scene; the same parameters give the same bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PortParams {
    pub preset: Preset,
    pub seed: u64,
    /// Requested `[W, H]` in metres; the scene is rounded to whole cells.
    pub size: [f64; 2],
    /// Mesh grid cell, metres.
    pub cell: f64,
    /// Texture resolution, metres per texel.
    pub texel: f64,
    /// Texels of padding around each atlas chart (painted with the chart's surroundings).
    pub gutter: u32,
    /// Largest texture side; more pages (images) are used when one does not fit.
    pub max_texture: u32,
    pub sun: Sun,
    /// Per-channel multiplier of the sRGB ground color inside cast shadows.
    pub shadow_factor: [f64; 3],
    /// World position of the scene frame's origin (the GLB root translation).
    pub origin: [f64; 3],
}

impl PortParams {
    pub fn preset(preset: Preset, seed: u64) -> Self {
        let size = match preset {
            Preset::Test => [60.0, 40.0],
            Preset::Demo => [150.0, 100.0],
            Preset::Bench => [400.0, 300.0],
            Preset::Port2 => [160.0, 110.0],
            Preset::Quality => [76.0, 60.0],
        };
        let sun = if preset == Preset::Port2 {
            Sun {
                azimuth_deg: 215.0,
                elevation_deg: 40.0,
            }
        } else {
            Sun {
                azimuth_deg: 135.0,
                elevation_deg: 35.0,
            }
        };
        PortParams {
            preset,
            seed,
            size,
            cell: 0.2,
            texel: 0.05,
            gutter: 4,
            max_texture: 8192,
            sun,
            shadow_factor: [0.42, 0.45, 0.52],
            // Roughly Bremerhaven in UTM 32N: exercises the f64 origin of every stage.
            origin: [472_000.0, 5_930_000.0, 0.0],
        }
    }

    /// Number of grid cells along x and y.
    pub fn cells(&self) -> (usize, usize) {
        (
            (self.size[0] / self.cell).round().max(1.0) as usize,
            (self.size[1] / self.cell).round().max(1.0) as usize,
        )
    }

    /// The scene's actual extent `[W, H]` (whole cells).
    pub fn extent(&self) -> [f64; 2] {
        let (nx, ny) = self.cells();
        [nx as f64 * self.cell, ny as f64 * self.cell]
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::invalid(m));
        if !(self.cell.is_finite() && (0.02..=5.0).contains(&self.cell)) {
            return bad(format!("cell {} m: expected 0.02 to 5 m", self.cell));
        }
        if !(self.texel.is_finite() && (0.005..=1.0).contains(&self.texel)) {
            return bad(format!("texel {} m: expected 0.005 to 1 m", self.texel));
        }
        let [w, h] = self.size;
        if !(w.is_finite() && h.is_finite() && w >= 40.0 && h >= 30.0) {
            return bad(format!(
                "size {w}×{h} m: at least 40×30 m is needed for the layout"
            ));
        }
        let (nx, ny) = self.cells();
        if nx > 20_000 || ny > 20_000 {
            return bad(format!("{nx}×{ny} cells: more than 20000 per side"));
        }
        let texels = (w / self.texel) * (h / self.texel);
        if texels > 1.2e9 {
            return bad(format!(
                "{:.0} Mtexels of texture: use a coarser --texel or a smaller --size",
                texels / 1e6
            ));
        }
        if !(256..=16384).contains(&self.max_texture) || self.gutter > 64 {
            return bad("max_texture must be 256-16384 and gutter at most 64".into());
        }
        let s = &self.sun;
        if !(s.azimuth_deg.is_finite() && s.elevation_deg > 5.0 && s.elevation_deg <= 90.0) {
            return bad(format!(
                "sun elevation {}°: expected more than 5° and at most 90°",
                s.elevation_deg
            ));
        }
        if self.shadow_factor.iter().any(|f| !(0.0..=1.0).contains(f)) {
            return bad("shadow factor must be in [0, 1]".into());
        }
        if self.origin.iter().any(|v| !v.is_finite()) || self.origin[2] != 0.0 {
            return bad("origin must be finite with z = 0".into());
        }
        Ok(())
    }
}

/// The bare ground: water south of the quay edge, a planar quay north of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ground {
    pub water_z: f64,
    /// Scene-frame y of the (straight, east-west) quay edge.
    pub quay_edge_y: f64,
    /// Quay height at the edge at `x = 0`.
    pub quay_z: f64,
    /// Quay plane slope `[dz/dx, dz/dy]` (drainage).
    pub quay_slope: [f64; 2],
    /// Built steps standing on the ground: piers, loading docks, buildings (flat tops; the
    /// last one containing a point wins). Part of the clean scene, never removed.
    #[serde(default)]
    pub structures: Vec<Structure>,
}

/// What a [`Structure`] is, for painting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StructureKind {
    /// A timber pier reaching from the quay into the water.
    Pier,
    /// A loading dock: a concrete platform at truck-bed height along a building.
    Dock,
    /// A warehouse roof.
    Building,
}

/// An axis-aligned block with a flat top at `z` (scene frame).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Structure {
    pub kind: StructureKind,
    /// `[min_x, min_y, max_x, max_y]`.
    pub rect: [f64; 4],
    pub z: f64,
}

impl Structure {
    #[inline]
    pub fn contains(&self, x: f64, y: f64) -> bool {
        let r = &self.rect;
        x >= r[0] && x < r[2] && y >= r[1] && y < r[3]
    }
}

impl Ground {
    /// The analytic ground height (discontinuous at the quay edge and at structures).
    #[inline]
    pub fn height(&self, x: f64, y: f64) -> f64 {
        if let Some(s) = self.structure_at(x, y) {
            return s.z;
        }
        self.bare_height(x, y)
    }

    /// The water or the quay plane, ignoring structures.
    #[inline]
    pub fn bare_height(&self, x: f64, y: f64) -> f64 {
        if y < self.quay_edge_y {
            self.water_z
        } else {
            self.quay_z + self.quay_slope[0] * x + self.quay_slope[1] * (y - self.quay_edge_y)
        }
    }

    /// The structure whose block contains `(x, y)`, if any.
    #[inline]
    pub fn structure_at(&self, x: f64, y: f64) -> Option<&Structure> {
        self.structures.iter().rev().find(|s| s.contains(x, y))
    }
}

/// A row of parking bays (painted lines), bays `bay` metres wide along x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BayRow {
    pub x0: f64,
    pub x1: f64,
    pub y0: f64,
    pub y1: f64,
    pub bay: f64,
}

/// Where the painted areas are (used for the texture; informational in `port.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Layout {
    /// Width of the light concrete coping along the quay edge.
    pub coping: f64,
    /// y of the yellow dashed safety line on the apron.
    pub safety_line_y: f64,
    /// y range of the concrete apron along the quay.
    pub apron: [f64; 2],
    /// y range of the two-lane road.
    pub road: [f64; 2],
    /// `[min_x, min_y, max_x, max_y]` of the asphalt parking area.
    pub parking_area: [f64; 4],
    pub bay_rows: Vec<BayRow>,
    /// `[min_x, min_y, max_x, max_y]` of the container yard (paved).
    pub yard: [f64; 4],
    /// North of this y: a grass verge.
    pub grass_y: f64,
    /// y of the crane rails on the apron (steel lines along x).
    #[serde(default)]
    pub rails: Vec<f64>,
    /// y of the painted lane lines along the container yard's aisles.
    #[serde(default)]
    pub yard_lanes: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    Car,
    /// A lorry (cab and box trailer), e.g. backed onto a loading dock.
    Truck,
    Container,
    /// A ship or a small boat.
    Vessel,
}

impl Kind {
    pub fn as_str(self) -> &'static str {
        match self {
            Kind::Car => "car",
            Kind::Truck => "truck",
            Kind::Container => "container",
            Kind::Vessel => "vessel",
        }
    }

    /// The class quality is reported for.
    pub fn class(self) -> Class {
        match self {
            Kind::Car | Kind::Truck => Class::Vehicle,
            Kind::Container => Class::Container,
            Kind::Vessel => Class::Vessel,
        }
    }
}

/// The object classes whose fill is scored on its own (an average hides the vessel).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Class {
    Vehicle,
    Container,
    Vessel,
}

impl Class {
    pub const ALL: [Class; 3] = [Class::Vehicle, Class::Container, Class::Vessel];

    pub fn as_str(self) -> &'static str {
        match self {
            Class::Vehicle => "vehicle",
            Class::Container => "container",
            Class::Vessel => "vessel",
        }
    }

    pub fn parse(s: &str) -> Option<Class> {
        Class::ALL.into_iter().find(|c| c.as_str() == s)
    }
}

/// What a part is, for painting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    CarBody,
    CarCabin,
    Container,
    Deck,
    Hatch,
    Superstructure,
    Funnel,
    TruckCab,
    TruckBox,
}

/// A vertical prism: a convex footprint (counter-clockwise) with a flat top.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Part {
    pub role: Role,
    pub polygon: Vec<P2>,
    pub top_z: f64,
}

/// One removable object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Occluder {
    pub id: u32,
    pub kind: Kind,
    /// Convex, counter-clockwise; the union of the parts.
    pub footprint: Vec<P2>,
    /// Ground height under the object.
    pub base_z: f64,
    /// Highest top above `base_z`.
    pub height: f64,
    pub top_z: f64,
    pub center: P2,
    /// Heading of the long axis, degrees counter-clockwise from +x (east).
    pub yaw_deg: f64,
    pub length: f64,
    pub width: f64,
    /// Main sRGB color.
    pub color: [u8; 3],
    /// For containers: how many are stacked.
    #[serde(default)]
    pub stack: u32,
    pub parts: Vec<Part>,
}

/// A spatial index over parts and their shadow sweeps: uniform bins.
#[derive(Debug, Clone, Default)]
struct Index {
    x0: f64,
    y0: f64,
    bin: f64,
    nx: usize,
    ny: usize,
    /// Per bin, `(occluder, part)` whose polygon's bbox touches it.
    parts: Vec<Vec<(u32, u32)>>,
    /// Per bin, `(occluder, part)` whose shadow sweep's bbox touches it.
    casters: Vec<Vec<(u32, u32)>>,
}

impl Index {
    fn build(occ: &[Occluder], sun: &Sun, extent: [f64; 2], min_ground: f64) -> Index {
        let bin = 4.0;
        let mut lo = [-8.0f64, -8.0f64];
        let mut hi = [extent[0] + 8.0, extent[1] + 8.0];
        let sweeps: Vec<Vec<[f64; 4]>> = occ
            .iter()
            .map(|o| {
                o.parts
                    .iter()
                    .map(|p| {
                        let d = sun.shadow_offset((p.top_z - min_ground).max(0.0));
                        geom::bbox(&geom::sweep(&p.polygon, d))
                    })
                    .collect()
            })
            .collect();
        for b in sweeps.iter().flatten() {
            lo = [lo[0].min(b[0]), lo[1].min(b[1])];
            hi = [hi[0].max(b[2]), hi[1].max(b[3])];
        }
        let nx = ((hi[0] - lo[0]) / bin).ceil() as usize + 1;
        let ny = ((hi[1] - lo[1]) / bin).ceil() as usize + 1;
        let mut ix = Index {
            x0: lo[0],
            y0: lo[1],
            bin,
            nx,
            ny,
            parts: vec![vec![]; nx * ny],
            casters: vec![vec![]; nx * ny],
        };
        for (oi, o) in occ.iter().enumerate() {
            for (pi, p) in o.parts.iter().enumerate() {
                let key = (oi as u32, pi as u32);
                for b in ix.bins(geom::bbox(&p.polygon)) {
                    ix.parts[b].push(key);
                }
                for b in ix.bins(sweeps[oi][pi]) {
                    ix.casters[b].push(key);
                }
            }
        }
        ix
    }

    fn bins(&self, b: [f64; 4]) -> Vec<usize> {
        let c0 = (((b[0] - self.x0) / self.bin).floor().max(0.0) as usize).min(self.nx - 1);
        let c1 = (((b[2] - self.x0) / self.bin).floor().max(0.0) as usize).min(self.nx - 1);
        let r0 = (((b[1] - self.y0) / self.bin).floor().max(0.0) as usize).min(self.ny - 1);
        let r1 = (((b[3] - self.y0) / self.bin).floor().max(0.0) as usize).min(self.ny - 1);
        let mut v = vec![];
        for r in r0..=r1 {
            for c in c0..=c1 {
                v.push(r * self.nx + c);
            }
        }
        v
    }

    #[inline]
    fn bin_of(&self, x: f64, y: f64) -> Option<usize> {
        let c = ((x - self.x0) / self.bin).floor();
        let r = ((y - self.y0) / self.bin).floor();
        (c >= 0.0 && r >= 0.0 && (c as usize) < self.nx && (r as usize) < self.ny)
            .then(|| r as usize * self.nx + c as usize)
    }
}

/// The analytic scene: ground, layout, occluders and sun. Cheap to build; everything the
/// truth needs, without meshes or textures.
#[derive(Debug, Clone)]
pub struct PortModel {
    pub params: PortParams,
    pub ground: Ground,
    pub layout: Layout,
    pub occluders: Vec<Occluder>,
    index: Index,
}

impl PortModel {
    pub fn new(
        params: PortParams,
        ground: Ground,
        layout: Layout,
        occluders: Vec<Occluder>,
    ) -> Self {
        // The lowest ground any shadow can fall on bounds every shadow's length.
        let min_ground = ground.water_z.min(ground.quay_z) - 1.0;
        let index = Index::build(&occluders, &params.sun, params.extent(), min_ground);
        PortModel {
            params,
            ground,
            layout,
            occluders,
            index,
        }
    }

    /// Lays out a scene from its parameters (no meshes, no textures).
    pub fn layout(params: &PortParams) -> Result<Self> {
        params.validate()?;
        let (ground, layout, occ) = layout::build(params);
        Ok(PortModel::new(params.clone(), ground, layout, occ))
    }

    /// Reads the model back from a `port.json` written by [`PortScene::write`].
    pub fn from_json(path: &Path) -> Result<Self> {
        let d: PortDescription = deocclude::fsx::read_json(path)?;
        d.params
            .validate()
            .map_err(|e| Error::format(path, format!("params: {e}")))?;
        for o in &d.occluders {
            let ok_poly = |p: &[P2]| {
                p.len() >= 3 && p.iter().flatten().all(|v| v.is_finite()) && geom::area(p) > 0.0
            };
            if !ok_poly(&o.footprint)
                || o.parts.is_empty()
                || o.parts
                    .iter()
                    .any(|p| !ok_poly(&p.polygon) || !p.top_z.is_finite())
            {
                return Err(Error::format(
                    path,
                    format!(
                        "occluder {}: footprint or parts are not counter-clockwise polygons",
                        o.id
                    ),
                ));
            }
        }
        Ok(PortModel::new(d.params, d.ground, d.layout, d.occluders))
    }

    pub fn sun(&self) -> Sun {
        self.params.sun
    }

    pub fn extent(&self) -> [f64; 2] {
        self.params.extent()
    }

    /// The analytic ground height (what the clean grid samples at its vertices).
    pub fn ground_height(&self, x: f64, y: f64) -> f64 {
        self.ground.height(x, y)
    }

    /// The occluder whose footprint contains `(x, y)`, if any.
    pub fn occluder_at(&self, x: f64, y: f64) -> Option<&Occluder> {
        let b = self.index.bin_of(x, y)?;
        self.index.parts[b]
            .iter()
            .map(|&(o, _)| &self.occluders[o as usize])
            .find(|o| geom::contains(&o.footprint, [x, y]))
    }

    /// Whether `(x, y)` lies inside any occluder footprint (the truth occluder mask).
    pub fn is_occluder(&self, x: f64, y: f64) -> bool {
        self.occluder_at(x, y).is_some()
    }

    /// The highest part whose prism contains `(x, y)`: `(occluder, part)`.
    pub fn top_part(&self, x: f64, y: f64) -> Option<(&Occluder, &Part)> {
        let b = self.index.bin_of(x, y)?;
        let mut best: Option<(&Occluder, &Part)> = None;
        for &(oi, pi) in &self.index.parts[b] {
            let o = &self.occluders[oi as usize];
            let p = &o.parts[pi as usize];
            if best.is_none_or(|(_, bp)| p.top_z > bp.top_z) && geom::contains(&p.polygon, [x, y]) {
                best = Some((o, p));
            }
        }
        best
    }

    /// The true (un-draped) surface: the ground or the top of the highest part above it.
    pub fn true_surface(&self, x: f64, y: f64) -> f64 {
        let g = self.ground.height(x, y);
        self.top_part(x, y).map_or(g, |(_, p)| p.top_z.max(g))
    }

    /// Whether the point `(x, y, z)` lies in the shadow of an occluder: the ray from it
    /// towards the sun passes through one of the occluder prisms.
    pub fn shadowed(&self, x: f64, y: f64, z: f64) -> bool {
        let Some(b) = self.index.bin_of(x, y) else {
            return false;
        };
        let sun = self.params.sun;
        let h = sun.horizontal();
        for &(oi, pi) in &self.index.casters[b] {
            let p = &self.occluders[oi as usize].parts[pi as usize];
            if p.top_z <= z + 1e-9 {
                continue;
            }
            let l = sun.shadow_length(p.top_z - z);
            if geom::segment_hits(&p.polygon, [x, y], [x + h[0] * l, y + h[1] * l]) {
                return true;
            }
        }
        false
    }

    /// The truth shadow mask: cast shadow on the clean ground, outside every footprint.
    pub fn is_shadow(&self, x: f64, y: f64) -> bool {
        !self.is_occluder(x, y) && self.shadowed(x, y, self.ground.height(x, y))
    }

    /// The clean grid (vertex heights of `port-clean.glb`).
    pub fn clean_grid(&self) -> HeightGrid {
        HeightGrid::sample(&self.params, |x, y| self.ground.height(x, y))
    }

    /// The draped grid (vertex heights of `port.glb`).
    pub fn surface_grid(&self) -> HeightGrid {
        HeightGrid::sample(&self.params, |x, y| self.true_surface(x, y))
    }

    /// Per occluder, the shadow polygons of its parts cast onto a horizontal plane at
    /// the occluder's base height (informational: the exact shadow, which also falls on
    /// ground of another height, is [`PortModel::is_shadow`]).
    pub fn shadow_polygons(&self) -> Vec<ShadowInfo> {
        self.occluders
            .iter()
            .map(|o| ShadowInfo {
                occluder: o.id,
                receiver_z: o.base_z,
                polygons: o
                    .parts
                    .iter()
                    .map(|p| {
                        geom::sweep(
                            &p.polygon,
                            self.params.sun.shadow_offset(p.top_z - o.base_z),
                        )
                    })
                    .collect(),
            })
            .collect()
    }
}

/// Vertex heights of the mesh grid: `(nx+1) × (ny+1)` posts, row-major from the south
/// (`j = 0` at `y = 0`), heights rounded to f32 as the mesh stores them.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightGrid {
    pub nx: usize,
    pub ny: usize,
    pub cell: f64,
    pub z: Vec<f32>,
}

impl HeightGrid {
    fn sample(params: &PortParams, f: impl Fn(f64, f64) -> f64 + Sync) -> HeightGrid {
        use rayon::prelude::*;
        let (nx, ny) = params.cells();
        let cell = params.cell;
        let mut z = vec![0f32; (nx + 1) * (ny + 1)];
        z.par_chunks_mut(nx + 1).enumerate().for_each(|(j, row)| {
            for (i, v) in row.iter_mut().enumerate() {
                *v = f(i as f64 * cell, j as f64 * cell) as f32;
            }
        });
        HeightGrid { nx, ny, cell, z }
    }

    #[inline]
    pub fn post(&self, i: usize, j: usize) -> f32 {
        self.z[j * (self.nx + 1) + i]
    }

    /// Height of the triangulated grid at `(x, y)`, `None` outside it. Cells are split
    /// along the south-west → north-east diagonal, as the meshes are.
    pub fn height(&self, x: f64, y: f64) -> Option<f64> {
        let (u, v) = (x / self.cell, y / self.cell);
        if !(u >= 0.0 && v >= 0.0 && u <= self.nx as f64 && v <= self.ny as f64) {
            return None;
        }
        let i = (u.floor() as usize).min(self.nx - 1);
        let j = (v.floor() as usize).min(self.ny - 1);
        let (fx, fy) = (u - i as f64, v - j as f64);
        let h00 = self.post(i, j) as f64;
        let h10 = self.post(i + 1, j) as f64;
        let h01 = self.post(i, j + 1) as f64;
        let h11 = self.post(i + 1, j + 1) as f64;
        Some(if fx >= fy {
            h00 + fx * (h10 - h00) + fy * (h11 - h10)
        } else {
            h00 + fy * (h01 - h00) + fx * (h11 - h01)
        })
    }
}

/// Shadow polygons of one occluder (see [`PortModel::shadow_polygons`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShadowInfo {
    pub occluder: u32,
    pub receiver_z: f64,
    pub polygons: Vec<Vec<P2>>,
}

/// `port.json`: parameters, conventions, the occluders and the atlas layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PortDescription {
    pub generator: deocclude::manifest::ToolInfo,
    pub params: PortParams,
    /// The scene frame in words.
    pub frame: String,
    /// `[W, H]` actually covered (whole cells) and the grid size in cells.
    pub extent: [f64; 2],
    pub cells: [usize; 2],
    pub sun_convention: String,
    /// Unit vector to the sun, scene frame.
    pub sun_direction: [f64; 3],
    pub ground: Ground,
    pub layout: Layout,
    pub occluders: Vec<Occluder>,
    pub shadows: Vec<ShadowInfo>,
    pub atlas: Atlas,
    pub counts: serde_json::Value,
    pub files: serde_json::Value,
    pub truth: serde_json::Value,
}

/// A generated scene: the model, both meshes and their height grids.
#[derive(Debug, Clone)]
pub struct PortScene {
    pub model: PortModel,
    pub surface: HeightGrid,
    pub clean: HeightGrid,
    pub atlas: Atlas,
    /// The occluded scene (`port.glb`).
    pub mesh: Mesh,
    /// The clean scene (`port-clean.glb`): same grid and atlas, no occluders or shadows.
    pub clean_mesh: Mesh,
}

/// Generates the whole scene in memory.
pub fn generate(params: &PortParams) -> Result<PortScene> {
    let model = PortModel::layout(params)?;
    let surface = model.surface_grid();
    let clean = model.clean_grid();
    let atlas = Atlas::build(params);
    let (occluded_img, clean_img) = paint::paint(&model, &atlas);
    let (mesh, clean_mesh) = mesh::build(&model, &atlas, &surface, &clean, occluded_img, clean_img);
    Ok(PortScene {
        model,
        surface,
        clean,
        atlas,
        mesh,
        clean_mesh,
    })
}

impl PortScene {
    /// Height of `port.glb` at `(x, y)` (scene frame), `None` outside the scene.
    pub fn surface_height(&self, x: f64, y: f64) -> Option<f64> {
        self.surface.height(x, y)
    }
    /// Height of `port-clean.glb` at `(x, y)`: exactly what rendering it gives.
    pub fn clean_height(&self, x: f64, y: f64) -> Option<f64> {
        self.clean.height(x, y)
    }
    pub fn ground_height(&self, x: f64, y: f64) -> f64 {
        self.model.ground_height(x, y)
    }
    pub fn is_occluder(&self, x: f64, y: f64) -> bool {
        self.model.is_occluder(x, y)
    }
    pub fn is_shadow(&self, x: f64, y: f64) -> bool {
        self.model.is_shadow(x, y)
    }
    pub fn sun(&self) -> Sun {
        self.model.sun()
    }
    pub fn occluders(&self) -> &[Occluder] {
        &self.model.occluders
    }
    /// The clean height on a raster whose pixel `(c, r)` has its centre at
    /// `(x0 + (c + 0.5)·gsd, y0 − (r + 0.5)·gsd)` (port scene frame), NaN outside the scene:
    /// what `bev-render` gives for `port-clean.glb` on such a patch.
    pub fn clean_height_map(
        &self,
        x0: f64,
        y0: f64,
        gsd: f64,
        width: u32,
        height: u32,
    ) -> HeightMap {
        self.height_map(&self.clean, x0, y0, gsd, width, height)
    }

    /// As [`PortScene::clean_height_map`], for the occluded surface (`port.glb`).
    pub fn surface_height_map(
        &self,
        x0: f64,
        y0: f64,
        gsd: f64,
        width: u32,
        height: u32,
    ) -> HeightMap {
        self.height_map(&self.surface, x0, y0, gsd, width, height)
    }

    fn height_map(
        &self,
        g: &HeightGrid,
        x0: f64,
        y0: f64,
        gsd: f64,
        width: u32,
        height: u32,
    ) -> HeightMap {
        let mut hm = HeightMap::new(width, height, f32::NAN);
        for r in 0..height {
            for c in 0..width {
                let (x, y) = (x0 + (c as f64 + 0.5) * gsd, y0 - (r as f64 + 0.5) * gsd);
                if let Some(z) = g.height(x, y) {
                    hm.set(c, r, z as f32);
                }
            }
        }
        hm
    }

    /// `(occluded, clean)`.
    pub fn meshes(&self) -> (&Mesh, &Mesh) {
        (&self.mesh, &self.clean_mesh)
    }

    pub fn counts(&self) -> serde_json::Value {
        let n = |k: Kind| self.occluders().iter().filter(|o| o.kind == k).count();
        serde_json::json!({
            "cars": n(Kind::Car),
            "trucks": n(Kind::Truck),
            "structures": self.model.ground.structures.len(),
            "containers": self.occluders().iter().filter(|o| o.kind == Kind::Container).map(|o| o.stack).sum::<u32>(),
            "container_stacks": n(Kind::Container),
            "vessels": n(Kind::Vessel),
            "vertices": self.mesh.vertex_count(),
            "triangles": self.mesh.triangle_count(),
            "atlas_pages": self.atlas.pages.len(),
            "charts": self.atlas.charts.len(),
        })
    }

    pub fn description(&self) -> PortDescription {
        let p = &self.model.params;
        let (nx, ny) = p.cells();
        PortDescription {
            generator: deocclude::manifest::ToolInfo::new("gen-scene", GENERATOR_VERSION),
            params: p.clone(),
            frame: "scene frame: metres, x east, y north, z up; world = origin + scene; the \
                    scene covers [0, W] x [0, H]"
                .into(),
            extent: p.extent(),
            cells: [nx, ny],
            sun_convention: "azimuth_deg: clockwise from north (+y) towards east (+x), of the \
                             direction TO the sun; elevation_deg above the horizon; shadows \
                             fall towards azimuth + 180 deg, length = height / tan(elevation)"
                .into(),
            sun_direction: p.sun.direction(),
            ground: self.model.ground.clone(),
            layout: self.model.layout.clone(),
            occluders: self.model.occluders.clone(),
            shadows: self.model.shadow_polygons(),
            atlas: self.atlas.clone(),
            counts: self.counts(),
            files: serde_json::json!({"occluded": "port.glb", "clean": "port-clean.glb"}),
            truth: serde_json::json!({
                "occluders": "255 where the pixel centre lies inside an occluder footprint polygon",
                "shadow": "255 where the pixel centre is outside every footprint and the ray from \
                           the clean ground point towards the sun passes through an occluder prism",
                "clean_height": "render port-clean.glb (piecewise-linear grid, cells split SW-NE)",
                "clean_color": "render port-clean.glb",
                "drape": "mesh vertices take the true surface height at their position, so each \
                          occluder edge is a ramp one cell wide straddling the footprint edge",
            }),
        }
    }

    /// Writes `port.glb`, `port-clean.glb` and `port.json` into `dir` (each file atomic;
    /// the JSON last, so its presence means the scene is complete).
    pub fn write(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        deocclude::mesh::glb::write(&dir.join("port.glb"), &self.mesh)?;
        deocclude::mesh::glb::write(&dir.join("port-clean.glb"), &self.clean_mesh)?;
        deocclude::fsx::write_json_atomic(&dir.join("port.json"), &self.description())
    }
}
