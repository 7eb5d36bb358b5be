//! Seeded smooth motion clips through the DOFs' ranges, for the dynamic examples of issue #18
//! (`sampling.mode = "clips"`): each clip starts at rest and stays within every DOF's
//! `[lower, upper]` with bounded speed and acceleration, and some end in a sudden stop.
//!
//! Per DOF `d` a sum of three sinusoids, `s(t) = c + sum_i a_i sin(omega_i t + phi_i)`, with
//! frequencies `omega_i / 2 pi` uniform in `[f_max / 4, f_max]`, random phases, and weights
//! `a_i = k (upper - lower) / 2 w_i` (`w_i >= 0` summing to one), the centre `c` uniform where
//! `s` stays in the range. The amplitude fraction `k`, drawn in `[0.5, 1]`, is lowered until
//! the sinusoids' speed `V_s = sum |a_i| omega_i` and acceleration `A_s = sum |a_i| omega_i^2`
//! are at most half the caps `v_max`, `a_max`.
//!
//! Start at rest: the clip blends in from the start pose `theta_0 = clamp(0, lower, upper)`
//! (the bind pose when it is in the range) with the quintic smoothstep `q(u) = 10 u^3 - 15 u^4 +
//! 6 u^5` (zero first and second derivatives at both ends):
//! `m(t) = theta_0 + q(t / T_r) (s(t) - theta_0)`, a convex combination, so it stays in the
//! range. With `B = max |s - theta_0|`, `|q'| <= 15/8` and `|q''| <= 10 / sqrt(3)`, the ramp
//! time `T_r` is the least that keeps `V_s + 15/8 B / T_r <= v_max` and
//! `A_s + 2 (15/8) V_s / T_r + 10 / sqrt(3) B / T_r^2 <= a_max` for every DOF (and at least
//! `MIN_RAMP`).
//!
//! Sudden stop: with chance `stop_fraction` the clip's time is warped after a random `t_s >=
//! T_r`: `theta(t) = m(tau(t))` with `tau' = 1 - q((t - t_s) / T_stop)` going from 1 to 0 in
//! `T_stop = max_d 15/8 V_s / (a_max - A_s)` (as sudden as the acceleration cap allows:
//! `|theta''| <= A_s + V_s |tau''| <= a_max`), then the pose holds to the clip's end, for at
//! least `MIN_HOLD`. The speed never exceeds `V_s` there.
//!
//! Seeds: training clip `c` draws from `ChaCha8Rng::seed_from_u64(seed)` on stream `c`;
//! validation and test clips from `holdout_seed` on streams `0..` and after them, so clips are
//! reproducible one by one, and train, validation and test clips are separate sequences (they
//! share no frame; all of them start from the same pose at rest).
use crate::config::GeneratorConfig;
use crate::generate::GenerateError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rig::Role;
use std::f64::consts::TAU;

/// Least ramp-in time (s).
pub const MIN_RAMP: f64 = 0.25;
/// Least hold after a sudden stop (s); a clip too short for it has no stop.
pub const MIN_HOLD: f64 = 0.5;
/// Sinusoids per DOF.
pub const COMPONENTS: usize = 3;

/// `max |q'|` of the quintic smoothstep.
const Q1: f64 = 1.875;
/// `max |q''|` of the quintic smoothstep, `10 / sqrt(3)`.
const Q2: f64 = 5.773_502_691_896_258;

/// Clip settings in SI units (radians, seconds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClipSettings {
    /// Frames per clip (>= 2).
    pub frames: usize,
    /// Frames per second.
    pub fps: f64,
    /// Speed cap `v_max` (rad/s).
    pub max_speed: f64,
    /// Acceleration cap `a_max` (rad/s^2).
    pub max_acceleration: f64,
    /// Largest sinusoid frequency (Hz).
    pub max_frequency: f64,
    /// Chance of a sudden stop, in 0..1.
    pub stop_fraction: f64,
}

impl ClipSettings {
    /// The settings of `cfg` (`sampling.frames`, `max_speed`, `max_acceleration`,
    /// `max_frequency`, `stop_fraction`, `dynamics.fps`), checked by
    /// [`GeneratorConfig::validate_dynamics`].
    pub fn from_config(cfg: &GeneratorConfig) -> Result<ClipSettings, GenerateError> {
        cfg.validate_dynamics()?;
        let s = &cfg.sampling;
        Ok(ClipSettings {
            frames: s.frames,
            fps: cfg.dynamics.fps,
            max_speed: s.max_speed.to_radians(),
            max_acceleration: s.max_acceleration.to_radians(),
            max_frequency: s.max_frequency,
            stop_fraction: s.stop_fraction,
        })
    }
}

/// One DOF's motion: the blended sum of sinusoids before the time warp.
#[derive(Clone, Debug, PartialEq)]
struct DofMotion {
    start: f64,
    centre: f64,
    amp: [f64; COMPONENTS],
    omega: [f64; COMPONENTS],
    phase: [f64; COMPONENTS],
}

/// A clip's motion, analytic in time: see the module doc.
#[derive(Clone, Debug, PartialEq)]
pub struct ClipMotion {
    dofs: Vec<DofMotion>,
    /// Ramp-in time `T_r` (s).
    pub ramp: f64,
    /// Sudden stop `(t_s, T_stop)` (s), if any.
    pub stop: Option<(f64, f64)>,
}

/// Quintic smoothstep `q(u)` and its first two derivatives, clamped outside `[0, 1]`.
fn smoothstep(u: f64) -> (f64, f64, f64) {
    if u <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if u >= 1.0 {
        return (1.0, 0.0, 0.0);
    }
    let u2 = u * u;
    (
        u2 * u * (10.0 - 15.0 * u + 6.0 * u2),
        30.0 * u2 * (1.0 - u) * (1.0 - u),
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )
}

impl ClipMotion {
    /// Draws a clip's motion for DOF limits `limits` (radians, `(D,)`) from `rng`.
    pub fn sample(limits: &[(f64, f64)], s: &ClipSettings, rng: &mut ChaCha8Rng) -> ClipMotion {
        let (vmax, amax) = (s.max_speed, s.max_acceleration);
        let mut dofs = Vec::with_capacity(limits.len());
        let mut ramp = MIN_RAMP;
        let mut t_stop: f64 = 0.0;
        for &(lo, hi) in limits {
            let start = 0.0f64.clamp(lo.min(hi), hi.max(lo));
            let half = 0.5 * (hi - lo).max(0.0);
            let mut omega = [0.0; COMPONENTS];
            let mut phase = [0.0; COMPONENTS];
            let mut w = [0.0; COMPONENTS];
            for i in 0..COMPONENTS {
                let f = s.max_frequency * (0.25 + 0.75 * rng.random::<f64>());
                omega[i] = TAU * f;
                phase[i] = TAU * rng.random::<f64>();
                w[i] = 0.05 + rng.random::<f64>();
            }
            let wsum: f64 = w.iter().sum();
            w.iter_mut().for_each(|x| *x /= wsum);
            let mut k = 0.5 + 0.5 * rng.random::<f64>();
            let v1: f64 = (0..COMPONENTS).map(|i| half * w[i] * omega[i]).sum();
            let a1: f64 = (0..COMPONENTS).map(|i| half * w[i] * omega[i] * omega[i]).sum();
            if v1 > 0.0 {
                k = k.min(0.5 * vmax / v1).min(0.5 * amax / a1);
            }
            let amp: [f64; COMPONENTS] = std::array::from_fn(|i| k * half * w[i]);
            let reach = k * half;
            let centre = (lo + reach) + (hi - lo - 2.0 * reach).max(0.0) * rng.random::<f64>();
            let vs = k * v1;
            let as_ = k * a1;
            // The ramp that keeps both caps with this DOF's reach from the start.
            let b = (centre - reach - start).abs().max((centre + reach - start).abs());
            if b > 0.0 {
                let speed_ramp = Q1 * b / (vmax - vs);
                let q = amax - as_;
                let lin = 2.0 * Q1 * vs;
                let acc_ramp = (lin + (lin * lin + 4.0 * q * Q2 * b).sqrt()) / (2.0 * q);
                ramp = ramp.max(speed_ramp).max(acc_ramp);
            }
            if vs > 0.0 {
                t_stop = t_stop.max(Q1 * vs / (amax - as_));
            }
            dofs.push(DofMotion { start, centre, amp, omega, phase });
        }
        let duration = (s.frames - 1) as f64 / s.fps;
        let wants_stop = rng.random::<f64>() < s.stop_fraction;
        let latest = duration - MIN_HOLD - t_stop;
        let u = rng.random::<f64>();
        let stop = (wants_stop && t_stop > 0.0 && latest >= ramp)
            .then_some((ramp + (latest - ramp) * u, t_stop));
        ClipMotion { dofs, ramp, stop }
    }

    /// Number of DOFs `D`.
    pub fn dof_count(&self) -> usize {
        self.dofs.len()
    }

    /// Warped time `tau(t)` and its derivatives `tau'`, `tau''`.
    fn warp(&self, t: f64) -> (f64, f64, f64) {
        match self.stop {
            Some((ts, ds)) if t > ts => {
                let u = (t - ts) / ds;
                if u >= 1.0 {
                    return (ts + 0.5 * ds, 0.0, 0.0);
                }
                let (q, q1, _) = smoothstep(u);
                let u2 = u * u;
                // Integral of q from 0 to u: 5/2 u^4 - 3 u^5 + u^6.
                let iq = u2 * u2 * (2.5 - 3.0 * u + u2);
                (ts + ds * (u - iq), 1.0 - q, -q1 / ds)
            }
            _ => (t, 1.0, 0.0),
        }
    }

    /// Pose, velocity and acceleration at time `t` (s) into `theta`, `dtheta`, `ddtheta`
    /// (radians, rad/s, rad/s^2; shape `(D,)` each).
    pub fn eval(&self, t: f64, theta: &mut [f64], dtheta: &mut [f64], ddtheta: &mut [f64]) {
        let (tau, tau1, tau2) = self.warp(t);
        let (wq, wq1, wq2) = smoothstep(tau / self.ramp);
        let (w1, w2) = (wq1 / self.ramp, wq2 / (self.ramp * self.ramp));
        for (d, m) in self.dofs.iter().enumerate() {
            let (mut s, mut s1, mut s2) = (m.centre, 0.0, 0.0);
            for i in 0..COMPONENTS {
                let (sn, cs) = (m.omega[i] * tau + m.phase[i]).sin_cos();
                s += m.amp[i] * sn;
                s1 += m.amp[i] * m.omega[i] * cs;
                s2 -= m.amp[i] * m.omega[i] * m.omega[i] * sn;
            }
            let e = s - m.start;
            let x = m.start + wq * e;
            let x1 = w1 * e + wq * s1;
            let x2 = w2 * e + 2.0 * w1 * s1 + wq * s2;
            theta[d] = x;
            dtheta[d] = x1 * tau1;
            ddtheta[d] = x2 * tau1 * tau1 + x1 * tau2;
        }
    }
}

/// One motion clip: its frames' poses and role.
#[derive(Clone, Debug, PartialEq)]
pub struct Clip {
    /// Role of every frame of the clip.
    pub role: Role,
    /// Poses at frames `f / fps`, radians, shape `(frames, D)`.
    pub poses: Vec<f64>,
    /// The motion the frames sample.
    pub motion: ClipMotion,
}

impl Clip {
    /// Samples clip `stream` of `seed` for DOF limits `limits` (radians, `(D,)`).
    pub fn sample(
        limits: &[(f64, f64)],
        s: &ClipSettings,
        seed: u64,
        stream: u64,
        role: Role,
    ) -> Clip {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        let motion = ClipMotion::sample(limits, s, &mut rng);
        let d = limits.len();
        let mut poses = vec![0.0; s.frames * d];
        let (mut v, mut a) = (vec![0.0; d], vec![0.0; d]);
        for (f, p) in poses.chunks_mut(d.max(1)).enumerate().take(s.frames) {
            motion.eval(f as f64 / s.fps, p, &mut v, &mut a);
            // Round-off of the blend must not leave the range.
            for (x, &(lo, hi)) in p.iter_mut().zip(limits) {
                *x = x.clamp(lo.min(hi), hi.max(lo));
            }
        }
        Clip { role, poses, motion }
    }

    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.poses.len().checked_div(self.motion.dof_count()).unwrap_or(0)
    }
}

/// The clips of `cfg` for `skeleton`'s DOF limits: `sampling.clips` training clips from
/// `sampling.seed`, then `validation_clips` and `test_clips` from `holdout_seed`.
pub fn plan_clips(
    cfg: &GeneratorConfig,
    skeleton: &rig::Skeleton,
) -> Result<Vec<Clip>, GenerateError> {
    let settings = ClipSettings::from_config(cfg)?;
    let limits: Vec<(f64, f64)> = skeleton.dofs.iter().map(|d| (d.lower, d.upper)).collect();
    let s = &cfg.sampling;
    let mut clips = Vec::with_capacity(s.clips + s.validation_clips + s.test_clips);
    for c in 0..s.clips {
        clips.push(Clip::sample(&limits, &settings, s.seed, c as u64, Role::Train));
    }
    for c in 0..s.validation_clips + s.test_clips {
        let role = if c < s.validation_clips { Role::Validation } else { Role::Test };
        clips.push(Clip::sample(&limits, &settings, s.holdout_seed, c as u64, role));
    }
    Ok(clips)
}

/// One solved frame of a clip.
#[derive(Clone, Debug, PartialEq)]
pub struct ClipFrame {
    /// Solver status of the frame (frame 0: the quasi-static solve of the start pose).
    pub status: rig::ExampleStatus,
    /// Offsets of the render vertices from the bind position, shape `(I, 3)`.
    pub offsets: Vec<f32>,
}

/// Solves `clip` frame by frame: frame 0 is the quasi-static equilibrium of the start pose (from
/// the bind shape, in sub-steps of at most `solver.max_step` degrees), at rest; every later frame
/// is one backward-Euler step ([`crate::fem::dynamic::step`], `h = 1 / dynamics.fps`, Rayleigh
/// `dynamics.alpha`, `dynamics.beta`, the densities of `materials`, the tolerance, iteration cap
/// and `newton` of `solver`) to the frame's pose. One clip is one sequential solve (no
/// parallelism inside; clips are independent, so a caller may solve them in parallel). Returns
/// `(frames,)` frames.
pub fn solve_clip(
    prep: &crate::generate::Prepared,
    cfg: &GeneratorConfig,
    clip: &Clip,
) -> Result<Vec<ClipFrame>, GenerateError> {
    let d = prep.asset.skeleton.dof_count();
    if clip.motion.dof_count() != d {
        return Err(GenerateError::Config {
            field: "sampling.clips".into(),
            reason: format!("the clip has {} DOFs, the skeleton {d}", clip.motion.dof_count()),
        });
    }
    solve_clip_poses(prep, cfg, &clip.poses, clip.frame_count())
}

/// [`solve_clip`] from the clip's poses alone: `frames` frames, `poses` of shape `(frames, D)`
/// radians (what the engine stores in its plan).
pub fn solve_clip_poses(
    prep: &crate::generate::Prepared,
    cfg: &GeneratorConfig,
    poses: &[f64],
    frames: usize,
) -> Result<Vec<ClipFrame>, GenerateError> {
    use crate::fem::dynamic::{step, DynamicModel, DynamicWorkspace, StepSettings};
    use crate::fem::solve::{solve_pose, SolveSettings, Workspace};
    use nalgebra::{Isometry3, Matrix3};
    cfg.validate_dynamics()?;
    let sk = &prep.asset.skeleton;
    let d = sk.dof_count();
    if poses.len() != frames * d || frames == 0 {
        return Err(GenerateError::Config {
            field: "sampling.frames".into(),
            reason: format!("{} pose values for {frames} frames of {d} DOFs", poses.len()),
        });
    }
    let model = &prep.model;
    let dynm = DynamicModel::from_materials(model, &cfg.materials).map_err(|e| {
        GenerateError::Config { field: "materials.density".into(), reason: e.to_string() }
    })?;
    let rest_inv: Vec<Isometry3<f64>> =
        sk.rest_world_transforms().iter().map(|t| t.inverse()).collect();
    let mut bones = vec![Isometry3::identity(); sk.joint_count()];
    let mut a_inv = vec![Matrix3::identity(); prep.asset.muscles.len()];
    let pose_at = |pose: &[f64], bones: &mut [Isometry3<f64>], a_inv: &mut [Matrix3<f64>]| {
        sk.skinning_transforms(pose, &rest_inv, bones)
            .map_err(|e| GenerateError::Config { field: "dofs".into(), reason: e.to_string() })?;
        crate::muscles::rest_shape_inverses(&prep.asset.muscles, bones, &cfg.materials, a_inv);
        Ok::<(), GenerateError>(())
    };
    let sv = &cfg.solver;
    let mut out = Vec::with_capacity(frames);
    // Frame 0: the quasi-static start, walked from the bind pose.
    let start = &poses[..d];
    let span = start.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let subs = ((span / sv.max_step.to_radians() - 1e-9).ceil() as usize).max(1);
    let mut qs = Workspace::new(model);
    let mut status = rig::ExampleStatus::default();
    let mut sub = vec![0.0; d];
    for s in 1..=subs {
        let t = s as f64 / subs as f64;
        sub.iter_mut().zip(start).for_each(|(x, v)| *x = v * t);
        pose_at(&sub, &mut bones, &mut a_inv)?;
        let settings = SolveSettings {
            tolerance: sv.tolerance,
            max_iterations: sv.max_iterations,
            newton: sv.newton,
        };
        status = solve_pose(model, &mut qs, &bones, &a_inv, settings);
    }
    out.push(ClipFrame { status, offsets: prep.render_offsets(&qs.x) });
    let mut ws = DynamicWorkspace::new(model);
    ws.x.copy_from_slice(&qs.x);
    let settings = StepSettings {
        h: 1.0 / cfg.dynamics.fps,
        alpha: cfg.dynamics.alpha,
        beta: cfg.dynamics.beta,
        tolerance: sv.tolerance,
        max_iterations: sv.max_iterations,
        newton: sv.newton,
    };
    for f in 1..frames {
        pose_at(&poses[f * d..(f + 1) * d], &mut bones, &mut a_inv)?;
        let status = step(model, &dynm, &mut ws, &bones, &a_inv, settings);
        out.push(ClipFrame { status, offsets: prep.render_offsets(&ws.x) });
    }
    Ok(out)
}
