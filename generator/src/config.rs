//! Configuration of `helperbones generate`: the asset description (surface, joints, bones,
//! DOFs, muscles, materials) and the sampling, meshing and solver settings. One TOML file holds
//! all of it; the built-in default is `data/dragonleg.toml`. Angles are degrees in the file.
use crate::asset::AssetError;
use crate::generate::GenerateError;
use serde::{Deserialize, Serialize};

/// The default configuration file (the DragonLeg), compiled in.
pub const DRAGONLEG_TOML: &str = include_str!("../../data/dragonleg.toml");

/// The Miranda-like humanoid (`[body]`, 24 joints, the right arm's 5 DOFs), compiled in for
/// tests and callers that want it without the file.
pub const MIRANDA_TOML: &str = include_str!("../../data/miranda.toml");

/// Everything `generate` needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorConfig {
    /// The procedural limb's surface, a swept tube. Ignored when `[body]` is given (and then
    /// an error unless left at its default). Default: the DragonLeg's.
    #[serde(default)]
    pub surface: SurfaceDesc,
    /// A branching body surface (torso, head, limbs) as a smooth union of cone capsules,
    /// replacing `[surface]`; with it no node is fixed by height (`surface.fixed_top` does not
    /// apply): the bone capsules hold the flesh. Default: none (the swept `[surface]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub body: Option<crate::body::BodyDesc>,
    /// Joints in parent-first order (not used with `--mesh`: the mesh's skin gives them; may
    /// then be left out). Default: pelvis, hip, knee, ankle, toe (none when left out of a file).
    #[serde(default)]
    pub joints: Vec<JointDesc>,
    /// Rigid bone capsules (their nodes follow the bone; not used with `--mesh`, whose capsules
    /// come from the skin's joints). Default: pelvis, thigh, shank, foot, toe (none when left
    /// out of a file).
    #[serde(default)]
    pub bones: Vec<BoneDesc>,
    /// The primary DOFs with limits and grid counts. Default: hip X/Y/Z, knee X, ankle X.
    pub dofs: Vec<DofDesc>,
    /// Virtual muscles (with `--mesh` placed on bones named after the skin's joints; none there:
    /// `envelope.auto_muscles`). Default: 11 (none when left out of a file).
    #[serde(default)]
    pub muscles: Vec<MuscleDesc>,
    /// Tissue materials. Default: see [`Materials`] (the DragonLeg's when left out of a file).
    #[serde(default = "default_materials")]
    pub materials: Materials,
    /// Pose sampling. Default: see [`Sampling`] (the DragonLeg's when left out of a file).
    #[serde(default = "default_sampling")]
    pub sampling: Sampling,
    /// TetGen settings. Default: see [`Meshing`] (the DragonLeg's when left out of a file).
    #[serde(default = "default_meshing")]
    pub meshing: Meshing,
    /// Quasi-static solver. Default: see [`SolverConfig`] (the DragonLeg's when left out of a
    /// file).
    #[serde(default = "default_solver")]
    pub solver: SolverConfig,
    /// The simulation envelope of a `--mesh` asset (unused by the procedural limb). Default:
    /// see [`crate::envelope::EnvelopeDesc`] (automatic).
    #[serde(default, skip_serializing_if = "crate::envelope::EnvelopeDesc::is_default")]
    pub envelope: crate::envelope::EnvelopeDesc,
    /// The simulation mesh, when it is not the render surface. Default: see
    /// [`SimulationDesc`] (the render surface).
    #[serde(default)]
    pub simulation: SimulationDesc,
    /// The dynamic step of `sampling.mode = "clips"`. Default: see [`Dynamics`] (60 fps,
    /// `alpha` 1, `beta` 0.002).
    #[serde(default, skip_serializing_if = "Dynamics::is_default")]
    pub dynamics: Dynamics,
}

/// The surface the FEM meshes, apart from the render surface the dataset stores. With every
/// field at its default the FEM meshes the render surface itself (each render vertex is a
/// node); otherwise the same limb (the swept tube, or the `[body]` at `cell`) is built again at
/// these resolutions, tetrahedralised, and
/// every render vertex is embedded in that mesh ([`crate::embed`]). The simulation tube's
/// radii are scaled by `sqrt(2 pi / (n sin(2 pi / n)))` for `n` vertices a ring, so each
/// polygonal ring has the round ring's area (the coarse limb has the render limb's volume).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationDesc {
    /// Rings of the simulation tube (0: `surface.rings`). Default: 0.
    pub rings: usize,
    /// Vertices per ring of the simulation tube (0: `surface.ring_vertices`). Default: 0.
    pub ring_vertices: usize,
    /// Grid cell of a `[body]` asset's simulation surface (metres; 0: `body.cell`, the render
    /// surface). Default: 0.
    pub cell: f64,
}

impl SimulationDesc {
    /// Does the FEM mesh the render surface itself?
    pub fn is_render_surface(&self, surface: &SurfaceDesc) -> bool {
        (self.rings == 0 || self.rings == surface.rings)
            && (self.ring_vertices == 0 || self.ring_vertices == surface.ring_vertices)
    }
}

fn default_materials() -> Materials {
    GeneratorConfig::default().materials
}
fn default_sampling() -> Sampling {
    GeneratorConfig::default().sampling
}
fn default_meshing() -> Meshing {
    GeneratorConfig::default().meshing
}
fn default_solver() -> SolverConfig {
    GeneratorConfig::default().solver
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        toml::from_str(DRAGONLEG_TOML).expect("data/dragonleg.toml parses (tested)")
    }
}

impl GeneratorConfig {
    /// Checks every value the generator would refuse, without meshing or solving: the TetGen
    /// switches, the procedural limb (surface, joints, DOF limits, bones, muscles: built, which
    /// is cheap), the sampling and the FEM settings ([`Self::validate_fem`]). The error names the
    /// dotted key within this configuration (`sampling.chunk`, `dofs[2].lower`; under
    /// `pipeline.toml`'s `[generator]` table prefix it with `generator.`) in a
    /// [`GenerateError::Config`].
    pub fn validate(&self) -> Result<(), GenerateError> {
        crate::tetgen::validate_switches(&self.meshing.switches).map_err(|e| {
            GenerateError::Config { field: "meshing.switches".into(), reason: e.to_string() }
        })?;
        crate::asset::build_asset(self).map_err(|e| match e {
            AssetError::Field { field, reason } => GenerateError::Config { field, reason },
        })?;
        self.validate_dynamics()?;
        crate::generate::check_sampling(self, None)?;
        self.validate_fem()
    }

    /// The values of the dynamic step and the motion clips (checked in every mode, though only
    /// `clips` uses them): `materials.{near_bone,muscle,fat}.density`, `dynamics.fps`,
    /// `dynamics.alpha`, `dynamics.beta` and the clip keys of `sampling` (`clips`, `frames`,
    /// `max_speed`, `max_acceleration`, `max_frequency`, `stop_fraction`).
    pub fn validate_dynamics(&self) -> Result<(), GenerateError> {
        let err =
            |field: &str, reason: String| GenerateError::Config { field: field.into(), reason };
        let m = &self.materials;
        for (key, mat) in [
            ("materials.near_bone.density", &m.near_bone),
            ("materials.muscle.density", &m.muscle),
            ("materials.fat.density", &m.fat),
        ] {
            if !(mat.density > 0.0 && mat.density.is_finite()) {
                return Err(err(
                    key,
                    format!("must be finite and > 0 (kg/m^3), got {}", mat.density),
                ));
            }
        }
        let d = &self.dynamics;
        if !(d.fps > 0.0 && d.fps.is_finite()) {
            return Err(err("dynamics.fps", format!("must be finite and > 0, got {}", d.fps)));
        }
        for (key, v) in [("dynamics.alpha", d.alpha), ("dynamics.beta", d.beta)] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(err(key, format!("must be finite and >= 0, got {v}")));
            }
        }
        let s = &self.sampling;
        if s.clips == 0 {
            return Err(err("sampling.clips", "must be >= 1".into()));
        }
        if s.frames < 2 {
            return Err(err("sampling.frames", format!("must be >= 2, got {}", s.frames)));
        }
        for (key, v) in [
            ("sampling.max_speed", s.max_speed),
            ("sampling.max_acceleration", s.max_acceleration),
            ("sampling.max_frequency", s.max_frequency),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(err(key, format!("must be finite and > 0, got {v}")));
            }
        }
        if !(0.0..=1.0).contains(&s.stop_fraction) {
            return Err(err(
                "sampling.stop_fraction",
                format!("must be in 0..1, got {}", s.stop_fraction),
            ));
        }
        let frames = (s.clips + s.validation_clips + s.test_clips) as f64 * s.frames as f64;
        if frames > crate::generate::MAX_POSES as f64 {
            return Err(err(
                "sampling.frames",
                format!(
                    "{frames:.0} frames in all clips: more than the {} a run may have",
                    crate::generate::MAX_POSES
                ),
            ));
        }
        Ok(())
    }

    /// The meshing and material values that meshing a limb needs (what
    /// [`crate::generate::prepare_asset`] refuses, also for a user's mesh):
    /// `meshing.bone_point_spacing`, `materials.volume_guard`, `materials.near_bone_guard`,
    /// `materials.volume_guard_below`.
    pub fn validate_fem(&self) -> Result<(), GenerateError> {
        let sp = self.meshing.bone_point_spacing;
        let min = crate::asset::MIN_BONE_POINT_SPACING;
        if !(sp >= min && sp.is_finite()) {
            return Err(GenerateError::Config {
                field: "meshing.bone_point_spacing".into(),
                reason: format!("{sp}: must be at least {min} m (and finite)"),
            });
        }
        let m = &self.materials;
        if !(m.volume_guard >= 0.0 && m.volume_guard.is_finite()) {
            return Err(GenerateError::Config {
                field: "materials.volume_guard".into(),
                reason: format!("must be finite and >= 0, got {}", m.volume_guard),
            });
        }
        if !(m.near_bone_guard >= 0.0 && m.near_bone_guard.is_finite()) {
            return Err(GenerateError::Config {
                field: "materials.near_bone_guard".into(),
                reason: format!("must be finite and >= 0, got {}", m.near_bone_guard),
            });
        }
        if !(m.volume_guard_below > 0.0 && m.volume_guard_below <= 1.0) {
            return Err(GenerateError::Config {
                field: "materials.volume_guard_below".into(),
                reason: format!("must be in (0, 1], got {}", m.volume_guard_below),
            });
        }
        Ok(())
    }
}

/// A generalised cylinder along a filleted polyline, closed by two caps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurfaceDesc {
    /// Control points of the centre line, top first (metres, Y up). Default: 6 points, 2.15 m tall.
    pub path: Vec<[f64; 3]>,
    /// Fillet radius at the interior control points (metres). Default: 0.25.
    pub fillet: f64,
    /// Radius profile: `[arc-length fraction, radius in metres]`, fractions ascending from 0 to 1.
    /// Default: the DragonLeg's (0.21 m at the hip to 0.04 m at the toe tip).
    pub radius: Vec<[f64; 2]>,
    /// Rings along the centre line, 2 to 4,096 (and rings x ring_vertices at most 1,000,000).
    /// Default: 37.
    pub rings: usize,
    /// Vertices per ring, 3 to 4,096. Default: 18 (with 2 cap centres: 668 vertices).
    pub ring_vertices: usize,
    /// Nodes closer than this to the top (metres) are fixed to the root joint (not used with
    /// `[body]`). Default: 0.06.
    pub fixed_top: f64,
}

impl Default for SurfaceDesc {
    /// The DragonLeg's surface (`data/dragonleg.toml`).
    fn default() -> Self {
        GeneratorConfig::default().surface
    }
}

/// A joint of the primary skeleton. Its frame: X lateral (world X), Y along the bone from its
/// first child back to the joint, Z = X x Y.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointDesc {
    /// Unique name. Default: see the file.
    pub name: String,
    /// Parent joint's name; none for the root.
    #[serde(default)]
    pub parent: Option<String>,
    /// World position in the bind pose (metres).
    pub position: [f64; 3],
}

/// A rigid bone capsule between two joints, moving with `joint`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoneDesc {
    /// Name, used by muscles. Default: see the file.
    pub name: String,
    /// Joint whose transform moves the bone (its segment starts there).
    pub joint: String,
    /// Joint where the segment ends.
    pub to: String,
    /// Capsule radius (metres).
    pub radius: f64,
    /// Part of the segment covered by the capsule, `[t0, t1]` in 0..1. Default: see the file.
    pub span: [f64; 2],
}

/// A primary DOF: a rotation channel of a joint, limits in degrees, grid count.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DofDesc {
    pub joint: String,
    /// `rotateX`, `rotateY` or `rotateZ`.
    pub channel: String,
    /// Lower limit (degrees).
    pub lower: f64,
    /// Upper limit (degrees).
    pub upper: f64,
    /// Grid samples between the limits, inclusive (>= 1; 1 samples the midpoint).
    pub samples: usize,
}

/// A point attached to a bone: on its axis at `t`, then `depth` metres out in the direction at
/// `angle` degrees around the axis (0 lateral +X, 90 front, 180 medial, 270 back).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Attachment {
    pub bone: String,
    pub t: f64,
    pub angle: f64,
    pub depth: f64,
}

/// A spindle-shaped muscle between an origin and an insertion on different bones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MuscleDesc {
    pub name: String,
    pub origin: Attachment,
    pub insertion: Attachment,
    /// Belly radius at the middle (metres); the spindle tapers to 0 at both ends.
    pub radius: f64,
}

/// Young's modulus (Pa), Poisson ratio and density of a region.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Material {
    pub young: f64,
    pub poisson: f64,
    /// Mass density (kg/m^3), used only by the dynamic step ([`crate::fem::dynamic`]): soft
    /// tissue is about 900 (fat) to 1,100 (muscle). Not written when at its default, so a config
    /// without it keeps its hash. Default: 1000.
    #[serde(default = "default_density", skip_serializing_if = "is_default_density")]
    pub density: f64,
}

/// The default tissue density (kg/m^3).
pub const DEFAULT_DENSITY: f64 = 1000.0;

fn default_density() -> f64 {
    DEFAULT_DENSITY
}

fn is_default_density(x: &f64) -> bool {
    *x == DEFAULT_DENSITY
}

/// The dynamic step of the clips (`[generator.dynamics]`): backward Euler at a fixed frame rate
/// with Rayleigh damping `C = alpha M + beta K` ([`crate::fem::dynamic`]). Not written when every
/// field is at its default, so a config without it keeps its hash.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Dynamics {
    /// Frames per second of the clips, one backward-Euler step per frame (`h = 1 / fps`).
    /// Default: 60.
    pub fps: f64,
    /// Mass-proportional damping `alpha` (1/s; damping ratio `alpha / (2 omega)` of a mode of
    /// angular frequency `omega`). Default: 1.
    pub alpha: f64,
    /// Stiffness-proportional damping `beta` (s; damping ratio `beta omega / 2`). Default: 0.002.
    pub beta: f64,
}

impl Default for Dynamics {
    fn default() -> Self {
        Dynamics { fps: 60.0, alpha: 1.0, beta: 0.002 }
    }
}

impl Dynamics {
    /// Every field at its default?
    pub fn is_default(&self) -> bool {
        *self == Dynamics::default()
    }
}

/// Tissue materials and the muscle model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Materials {
    /// Elements within `near_bone_distance` of a bone capsule. Default: 200 kPa, 0.4.
    pub near_bone: Material,
    /// Muscle elements. Default: 60 kPa, 0.45.
    pub muscle: Material,
    /// Everything else. Default: 10 kPa, 0.4.
    pub fat: Material,
    /// Distance from a capsule's surface that counts as near bone (metres). Default: 0.02.
    pub near_bone_distance: f64,
    /// Muscles on or off. Default: true.
    pub muscles_enabled: bool,
    /// Contraction per unit shortening: `c = gain (1 - L/L0)`. Default: 2.0.
    pub contraction_gain: f64,
    /// Largest contraction `c` (the fibre's rest length becomes `1 - c`). Default: 0.5.
    pub max_contraction: f64,
    /// Stiffness `k` of the volume guard against collapse and inversion, as a multiple of each
    /// muscle or fat element's bulk modulus `lambda + 2 mu / 3` (0 disables it; near-bone
    /// elements have their own, `near_bone_guard`): the energy `V k (J0 - J)^3 / (3 J0)` below `J0` (see
    /// [`crate::fem::element::guard_energy`]). On the DragonLeg it keeps the knee crease's skin
    /// from folding through itself. Default: 20.
    #[serde(default = "default_volume_guard")]
    pub volume_guard: f64,
    /// Volume ratio `J0` (of `J = det F`) below which the guard acts, in (0, 1]. Flesh is nearly
    /// incompressible, so few elements of a solve come near it, mostly where tissue is crushed
    /// (a bent knee's crease). Measured on the DragonLeg's knee at its 70-degree limit (270 grid
    /// poses, `generator/examples/inverted.rs`): at 0.5 the guard starts too late and a surface
    /// fat element of the crease still folds (half of the poses, with or without the near-bone
    /// guard); 0.6 leaves 1-3 poses; from 0.7 none. Higher is stiffer than it needs: the shank of
    /// a stiff limb bent 60 degrees follows its bone to 4.0 % of its displacement at 0.7 and
    /// 5.2 % at 0.75 (4.2 % at 0.5, where the crease folds). Default: 0.7 (0.5 before
    /// 2026-12-24).
    #[serde(default = "default_volume_guard_below")]
    pub volume_guard_below: f64,
    /// The same guard on the near-bone elements, as a multiple of their bulk modulus (0: off;
    /// same `J0`). Without it, on the DragonLeg's grid, an interior near-bone element 13 mm from
    /// the shank's capsule below the knee (one node on the bone, three free, rest quality 0.50,
    /// no surface node) inverts in every pose with the knee at its 70-degree limit (`J` about
    /// -0.35), now and then with a second one by the thigh: nothing pins them inverted, the guard
    /// was only missing there. Stiffer costs iterations, because that tissue, next to the
    /// Dirichlet nodes, is strongly deformed for a moment whenever the bones step: on the full
    /// DragonLeg grid, 1 gives 6.06 iterations per pose and no inverted element (with `J0` at
    /// 0.75: 5.96 at 1, 6.99 at 5; the old guard, 0 and 0.5, took 5.67 and left 772 of the
    /// 7,426 poses inverted). The Miranda-like body needs 5 (`data/miranda.toml`: a sliver at
    /// the shoulder, three nodes on the upper arm's bone). Not written when at its default.
    /// Default: 1 (0 before 2026-12-24).
    #[serde(
        default = "default_near_bone_guard",
        skip_serializing_if = "is_default_near_bone_guard"
    )]
    pub near_bone_guard: f64,
}

fn default_near_bone_guard() -> f64 {
    1.0
}

fn is_default_near_bone_guard(x: &f64) -> bool {
    *x == default_near_bone_guard()
}

fn default_volume_guard() -> f64 {
    20.0
}

fn default_volume_guard_below() -> f64 {
    0.7
}

/// How poses are chosen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sampling {
    /// `"grid"` (the full grid of the DOFs' `samples`) or `"lhs"` (Latin hypercube of `poses`).
    /// Default: "grid".
    pub mode: SamplingMode,
    /// Number of training poses in `lhs` mode. Default: 64.
    pub poses: usize,
    /// Seed of the `lhs` training poses. Default: 1.
    pub seed: u64,
    /// Validation poses, as a fraction of the training count, drawn uniformly off the grid.
    /// Default: 0.05.
    pub validation_fraction: f64,
    /// Test poses, as a fraction of the training count. Default: 0.05.
    pub test_fraction: f64,
    /// Seed of the validation and test poses (separate from `seed`). Default: 7.
    pub holdout_seed: u64,
    /// Poses per chunk: each chunk is solved by one worker along its path, warm-starting each
    /// pose from the previous one. Fixed, so results do not depend on the thread count.
    /// Default: 75.
    pub chunk: usize,
    /// Training motion clips in `clips` mode (seeded by `seed`; see [`crate::clips`]).
    /// Default: 16.
    #[serde(default = "default_clips", skip_serializing_if = "is_default_clips")]
    pub clips: usize,
    /// Frames per clip in `clips` mode, at `dynamics.fps` (at least 2). Default: 180.
    #[serde(default = "default_frames", skip_serializing_if = "is_default_frames")]
    pub frames: usize,
    /// Validation clips in `clips` mode (seeded by `holdout_seed`). Default: 2.
    #[serde(default = "default_holdout_clips", skip_serializing_if = "is_default_holdout_clips")]
    pub validation_clips: usize,
    /// Test clips in `clips` mode (seeded by `holdout_seed`, after the validation clips).
    /// Default: 2.
    #[serde(default = "default_holdout_clips", skip_serializing_if = "is_default_holdout_clips")]
    pub test_clips: usize,
    /// Largest DOF speed in a clip (degrees per second). Default: 360.
    #[serde(default = "default_max_speed", skip_serializing_if = "is_default_max_speed")]
    pub max_speed: f64,
    /// Largest DOF acceleration in a clip (degrees per second squared). Default: 3600.
    #[serde(
        default = "default_max_acceleration",
        skip_serializing_if = "is_default_max_acceleration"
    )]
    pub max_acceleration: f64,
    /// Largest frequency of a clip's sinusoids (Hz; each DOF sums 3 with frequencies between a
    /// quarter of this and this). Default: 1.
    #[serde(default = "default_max_frequency", skip_serializing_if = "is_default_max_frequency")]
    pub max_frequency: f64,
    /// Chance that a clip ends in a sudden stop (decelerating as fast as `max_acceleration`
    /// allows, then holding the pose to the clip's end, where the flesh jiggles), in 0..1.
    /// Default: 0.5.
    #[serde(default = "default_stop_fraction", skip_serializing_if = "is_default_stop_fraction")]
    pub stop_fraction: f64,
}

fn default_clips() -> usize {
    16
}
fn is_default_clips(x: &usize) -> bool {
    *x == default_clips()
}
fn default_frames() -> usize {
    180
}
fn is_default_frames(x: &usize) -> bool {
    *x == default_frames()
}
fn default_holdout_clips() -> usize {
    2
}
fn is_default_holdout_clips(x: &usize) -> bool {
    *x == default_holdout_clips()
}
fn default_max_speed() -> f64 {
    360.0
}
fn is_default_max_speed(x: &f64) -> bool {
    *x == default_max_speed()
}
fn default_max_acceleration() -> f64 {
    3600.0
}
fn is_default_max_acceleration(x: &f64) -> bool {
    *x == default_max_acceleration()
}
fn default_max_frequency() -> f64 {
    1.0
}
fn is_default_max_frequency(x: &f64) -> bool {
    *x == default_max_frequency()
}
fn default_stop_fraction() -> f64 {
    0.5
}
fn is_default_stop_fraction(x: &f64) -> bool {
    *x == default_stop_fraction()
}

/// How the training poses are chosen (`sampling.mode`); spelled `"grid"`, `"lhs"` and
/// `"clips"` in the file and in the JSON that cache keys hash.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplingMode {
    /// The full grid of the DOFs' `samples` between their limits.
    Grid,
    /// A Latin hypercube of `sampling.poses` poses, seeded by `sampling.seed`.
    Lhs,
    /// Seeded smooth motion clips ([`crate::clips`]), to be solved frame by frame by the
    /// dynamic step; planned by [`crate::clips::plan_clips`] (the dataset engine does not run
    /// them yet, and [`crate::generate::plan`] refuses this mode).
    Clips,
}

/// TetGen settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Meshing {
    /// TetGen switches (checked; `p` and `Y` are required). Default: "pYq1.414".
    pub switches: String,
    /// Spacing of the interior points seeded along each bone axis (metres), at least 0.001.
    /// Default: 0.05.
    pub bone_point_spacing: f64,
}

/// The quasi-static solve of each pose.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverConfig {
    /// Converged when `|f_free| <= tolerance * |f_ref|`, where `f_ref` is the elastic force on the
    /// free nodes with the bones posed and the flesh left in the bind shape. Default: 1e-5.
    pub tolerance: f64,
    /// Iteration limit per pose. Default: 60.
    pub max_iterations: u32,
    /// Largest DOF change (degrees) between consecutive solves along a path; larger steps are
    /// split into sub-steps (continuation). Default: 15.
    pub max_step: f64,
    /// Newton steps with the projected exact tangent instead of the warped-stiffness fixed
    /// point. Default: false.
    pub newton: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The mode keeps its file spelling (existing TOML stays valid; the JSON that cache keys
    /// hash is unchanged); an unknown one is refused when parsing.
    #[test]
    fn sampling_mode_spelling() {
        assert_eq!(serde_json::to_string(&SamplingMode::Grid).unwrap(), "\"grid\"");
        assert_eq!(serde_json::to_string(&SamplingMode::Lhs).unwrap(), "\"lhs\"");
        assert_eq!(serde_json::to_string(&SamplingMode::Clips).unwrap(), "\"clips\"");
        let mut t = toml::Table::try_from(GeneratorConfig::default()).unwrap();
        t["sampling"]["mode"] = toml::Value::String("lhs".into());
        let c: GeneratorConfig = toml::from_str(&toml::to_string(&t).unwrap()).unwrap();
        assert_eq!(c.sampling.mode, SamplingMode::Lhs);
        t["sampling"]["mode"] = toml::Value::String("random".into());
        assert!(toml::from_str::<GeneratorConfig>(&toml::to_string(&t).unwrap()).is_err());
    }

    /// The dynamics, density and clip keys are not written at their defaults (the config's
    /// JSON, hashed into cache keys, is unchanged), are written and read back otherwise, and
    /// `validate` names a bad one.
    #[test]
    fn dynamic_keys_are_not_written_at_their_defaults() {
        let c = GeneratorConfig::default();
        let json = serde_json::to_string(&c).unwrap();
        for key in [
            "dynamics",
            "density",
            "\"clips\"",
            "frames",
            "validation_clips",
            "test_clips",
            "max_speed",
            "max_acceleration",
            "max_frequency",
            "stop_fraction",
        ] {
            assert!(!json.contains(key), "{key} in {json}");
        }
        let mut d = c.clone();
        d.dynamics.fps = 30.0;
        d.materials.fat.density = 900.0;
        d.sampling.frames = 60;
        d.sampling.stop_fraction = 1.0;
        let json = serde_json::to_string(&d).unwrap();
        assert!(json.contains("\"dynamics\"") && json.contains("\"density\":900.0"), "{json}");
        let back: GeneratorConfig = toml::from_str(&toml::to_string(&d).unwrap()).unwrap();
        assert_eq!(back, d);
        let field = |c: &GeneratorConfig| match c.validate() {
            Err(GenerateError::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        };
        let mut e = c.clone();
        e.dynamics.beta = -1.0;
        assert_eq!(field(&e), "dynamics.beta");
        let mut e = c.clone();
        e.materials.near_bone.density = 0.0;
        assert_eq!(field(&e), "materials.near_bone.density");
        let mut e = c.clone();
        e.sampling.stop_fraction = 1.5;
        assert_eq!(field(&e), "sampling.stop_fraction");
        let mut e = c.clone();
        e.sampling.mode = SamplingMode::Clips;
        e.validate().unwrap();
        (e.sampling.clips, e.sampling.validation_clips, e.sampling.test_clips) = (0, 0, 0);
        assert_eq!(field(&e), "sampling.clips");
        // Unknown keys in the new table are refused.
        let mut t = toml::Table::try_from(&d).unwrap();
        t["dynamics"].as_table_mut().unwrap().insert("gamma".into(), toml::Value::Float(1.0));
        assert!(toml::from_str::<GeneratorConfig>(&toml::to_string(&t).unwrap()).is_err());
    }

    /// `validate` accepts the default and names the dotted key of a bad value of each kind it
    /// covers: switches, asset (DOF limits), sampling, FEM settings.
    #[test]
    fn validate_names_the_key() {
        let ok = GeneratorConfig::default();
        ok.validate().unwrap();
        let field = |c: &GeneratorConfig| match c.validate() {
            Err(GenerateError::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        };
        let mut c = ok.clone();
        c.meshing.switches = "pYz".into();
        assert_eq!(field(&c), "meshing.switches");
        let mut c = ok.clone();
        c.dofs[0].lower = c.dofs[0].upper + 1.0;
        assert!(field(&c).starts_with("dofs[0]"), "{}", field(&c));
        let mut c = ok.clone();
        c.sampling.chunk = 0;
        assert_eq!(field(&c), "sampling.chunk");
        let mut c = ok.clone();
        c.sampling.mode = SamplingMode::Lhs;
        c.sampling.poses = 0;
        assert_eq!(field(&c), "sampling.poses");
        let mut c = ok.clone();
        c.materials.volume_guard_below = 0.0;
        assert_eq!(field(&c), "materials.volume_guard_below");
    }
}
