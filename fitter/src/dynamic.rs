//! Identification of the dynamic helper controller: a stable, low-rank, discrete-time linear
//! state-space model from clips of skeleton motion and helper-channel residuals (Mukai &
//! Kuriyama, "Efficient Dynamic Skinning with Low-Rank Helper Bone Controllers", ACM TOG 35(4),
//! SIGGRAPH 2016: the jiggling part added to the 2015 static polynomial).
//!
//! # Data
//! A [`Clip`] holds inputs `u[t]`, shape `(T, m)`, and target outputs `y[t]`, shape `(T, p)`,
//! frames `dt` apart. The inputs are made from the poses by [`DynamicInput::clip_inputs`] (the
//! same code the runtime [`rig::Rig::step`] runs: `u = [theta, (theta[t] - theta[t-1]) / dt]` by
//! default, or the velocity alone); the outputs are the residual of the helper channels after the
//! static controller (the fitted channels minus the static prediction), for one helper (`p = 6`)
//! or several together. Every clip starts at rest: the state is 0 at its first frame, as a fresh
//! [`rig::DynamicState`] is. This module does no I/O and knows no dataset format.
//!
//! # Model
//! `x[t+1] = A x[t] + B u[t]`, `y[t] = C x[t] + D u[t]`, `n` states (the rank). Its Markov
//! parameters are `Y_0 = D`, `Y_k = C A^(k-1) B` (`k >= 1`), and
//! `y[t] = C A^L x[t-L] + sum_{k=0..L} Y_k u[t-k]`.
//!
//! # Method ([`identify`])
//! Inputs and outputs are first scaled to unit RMS per column over the training clips (the model
//! is unscaled at the end), so that the ridge and the errors weigh every channel alike.
//! 1. Markov parameters by least squares. The state `x[t-L]` is a linear function of the `q`
//!    frames of inputs and outputs before it (exactly, for noise-free data, once `q` reaches the
//!    observability index), so `y[t] = sum_{k=0..L} Y_k u[t-k] + sum_{i=1..q} (P_i u[t-L-i] +
//!    Q_i y[t-L-i])` holds with no truncation error whatever the decay of `A` (the past window
//!    plays the part of the observer in OKID: Juang, Phan, Horta & Longman 1993). The normal
//!    equations over every frame `t >= L + q` of every training clip, with ridge
//!    `ridge * tr(G) / N` (`N` unknowns per output), give `Y_0..Y_L`.
//! 2. Realisation by the eigensystem realisation algorithm (Juang & Pappa 1985, after Ho &
//!    Kalman 1966): block Hankel matrices `H0 = [Y_{i+j+1}]`, `H1 = [Y_{i+j+2}]`
//!    (`r = L / 2` block rows, `s = L - r` block columns), `H0 = U S V^T`, and for rank `n`
//!    `A = S_n^-1/2 U_n^T H1 V_n S_n^-1/2`, `B` = the first `m` columns of `S_n^1/2 V_n^T`,
//!    `C` = the first `p` rows of `U_n S_n^1/2` (a realisation balanced for the finite Hankel
//!    matrix; its `B` is replaced in step 4). Truncating the SVD is the low-rank step: the hard-threshold counterpart of the
//!    paper's nuclear-norm regularisation of the Hankel matrix, and the level-of-detail control
//!    (the Hankel singular values are reported).
//! 3. Stability by construction ([`stabilise`]): in the real Schur form `A = Q T Q^T` every
//!    diagonal block (a real eigenvalue, or a 2x2 block holding a complex-conjugate pair) whose
//!    eigenvalues exceed `rho_max` in modulus is scaled by `rho_max / |lambda|`: a pair moves
//!    radially as one block, so `Q T' Q^T` stays real; a 2x2 block with two real eigenvalues is
//!    scaled by its larger one. Then the spectral radius is checked and, if rounding left it
//!    above `rho_max`, the whole `A` is scaled down to it.
//! 4. Refit of the input weights given `A` and `C`: `B` and `D` by least squares on the
//!    training clips simulated from rest (`y` is linear in `B` and `D` for fixed `A` and `C`;
//!    the sensitivities `d y / d B_ij` are the outputs of `(A, e_i, C)` driven by `u_j`).
//! 5. Rank selection on the validation clips (the training clips when there are none): the
//!    normalised error `e_n = sum |y - y_hat|^2 / sum |y|^2` of each rank `n = 0..max_rank`
//!    (rank 0 is `y = D u`), simulated from rest; the smallest `n` with
//!    `e_n <= min e + rank_tolerance` is kept.
//!
//! The realisation is unique only up to a change of state basis: compare models by their Markov
//! parameters ([`DynamicModel::markov`]) and simulated outputs ([`DynamicModel::simulate`]).
use crate::FitError;
use nalgebra::DMatrix;
use rig::dynamic::{spectral_radius, ChannelRef, DynamicController, DynamicInput};
use serde::{Deserialize, Serialize};

/// Settings of the dynamic controller identification (`[controller.dynamic]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DynamicConfig {
    /// Identify a dynamic controller after the static one (needs training clips: sequences, not
    /// static examples). Default false.
    pub enabled: bool,
    /// What drives the model: `"pose_velocity"` (`u = [theta, dtheta/dt]`, `m = 2D`),
    /// `"velocity"` (`u = dtheta/dt`, `m = D`: no dynamic offset at a held pose),
    /// `"bone_velocity"` (the angular and linear velocity of every joint with a DOF in its own
    /// frame, `m = 6K`) or `"pose_bone_velocity"` (`theta` and those, `m = D + 6K`); see
    /// [`DynamicInput`]. Default "pose_velocity".
    pub input: DynamicInput,
    /// `L`: Markov parameters `Y_1..Y_L` estimated (the Hankel matrix has `L / 2` block rows and
    /// `L - L / 2` block columns). Default 40.
    pub horizon: usize,
    /// `q`: frames of inputs and outputs before the horizon that stand for the state (at least
    /// the observability index, about `n / p`). Default 10.
    pub past: usize,
    /// Largest rank (state dimension) tried. Default 8.
    pub max_rank: usize,
    /// Every eigenvalue of `A` larger in modulus is moved radially to this radius. Default
    /// 0.995.
    pub rho_max: f64,
    /// Ridge of the least-squares solves, relative to the mean diagonal of the normal matrix.
    /// Default 1e-9.
    pub ridge: f64,
    /// Rank selection keeps the smallest rank whose normalised validation error is within this
    /// of the best. Default 1e-3.
    pub rank_tolerance: f64,
    /// How the output channels are weighed against each other: `"rms"` (each channel scaled to
    /// unit RMS over the training clips) or `"vertex"` (the metric `M` of the vertex
    /// displacement the channels cause, `|y|_M^2 = y^T M y`, from the rig: see
    /// [`identify_with_metric`]; the identification then minimises an approximation of the
    /// vertex error, and the ranks are chosen on it). Default "rms"; left out of the JSON at
    /// the default.
    #[serde(skip_serializing_if = "OutputWeight::is_rms")]
    pub output_weight: OutputWeight,
    /// Rounds of output-error refinement after step 4, at every rank: `C` and `D` by least
    /// squares given `A` and `B` (the states simulated from rest), then `B` and `D` again given
    /// `A` and `C`. Each round lowers the training clips' simulation error (both solves are
    /// exact least squares of it, up to the ridge), which ERA's Markov fit does not minimise.
    /// Default 0; left out of the JSON at the default.
    #[serde(skip_serializing_if = "is_zero")]
    pub refine: usize,
    /// Weight of the frames after a stop (the skeleton still after it moved, as eval counts
    /// them) against the others in every fit and in the rank choice: the bar of issue #18 is on
    /// those frames. Default 1; left out of the JSON at the default.
    #[serde(skip_serializing_if = "is_one")]
    pub after_stop_weight: f64,
    /// One model per helper (its six channels, its own rank) instead of one of all helpers
    /// (used by the controller stage). Default false; left out of the JSON at the default.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub per_helper: bool,
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

fn is_zero(x: &usize) -> bool {
    *x == 0
}

/// [`DynamicConfig::output_weight`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputWeight {
    /// Every channel scaled to unit RMS.
    #[default]
    Rms,
    /// The vertex-displacement metric of the channels.
    Vertex,
}

impl OutputWeight {
    fn is_rms(&self) -> bool {
        *self == OutputWeight::Rms
    }
}

impl Default for DynamicConfig {
    fn default() -> Self {
        DynamicConfig {
            enabled: false,
            input: DynamicInput::PoseVelocity,
            horizon: 40,
            past: 10,
            max_rank: 8,
            rho_max: 0.995,
            ridge: 1e-9,
            rank_tolerance: 1e-3,
            output_weight: OutputWeight::Rms,
            refine: 0,
            after_stop_weight: 1.0,
            per_helper: false,
        }
    }
}

impl DynamicConfig {
    /// True at the defaults (for `skip_serializing_if`, so configs without the table keep their
    /// JSON and hash).
    pub fn is_default(&self) -> bool {
        *self == DynamicConfig::default()
    }

    /// Checks the values; a bad one is named `controller.dynamic.<key>`.
    pub fn validate(&self) -> Result<(), FitError> {
        let key = |k: &str| format!("controller.dynamic.{k}");
        if self.horizon < 2 {
            return Err(FitError::config(key("horizon"), "must be at least 2"));
        }
        if self.past == 0 {
            return Err(FitError::config(key("past"), "must be at least 1"));
        }
        if self.max_rank == 0 {
            return Err(FitError::config(key("max_rank"), "must be at least 1"));
        }
        if !(self.rho_max > 0.0 && self.rho_max < 1.0) {
            return Err(FitError::config(
                key("rho_max"),
                format!("must be in (0, 1), found {}", self.rho_max),
            ));
        }
        if !(self.ridge.is_finite() && self.ridge > 0.0) {
            return Err(FitError::config(
                key("ridge"),
                format!("must be finite and > 0, found {}", self.ridge),
            ));
        }
        if !(self.after_stop_weight.is_finite() && self.after_stop_weight > 0.0) {
            return Err(FitError::config(
                key("after_stop_weight"),
                format!("must be finite and > 0, found {}", self.after_stop_weight),
            ));
        }
        if !(self.rank_tolerance.is_finite() && self.rank_tolerance >= 0.0) {
            return Err(FitError::config(
                key("rank_tolerance"),
                format!("must be finite and >= 0, found {}", self.rank_tolerance),
            ));
        }
        Ok(())
    }
}

/// One clip: inputs and target outputs at frames `dt` apart, starting at rest.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Clip {
    /// `u[t]`, shape `(T, m)`.
    pub u: Vec<f64>,
    /// `y[t]`, shape `(T, p)`.
    pub y: Vec<f64>,
    /// Weight of each frame in every least-squares fit and error, shape `(T,)`; empty: all 1.
    pub w: Vec<f64>,
}

impl Clip {
    /// Weight of frame `t`.
    #[inline]
    fn weight(&self, t: usize) -> f64 {
        self.w.get(t).copied().unwrap_or(1.0)
    }
}

/// The validation error of one candidate rank.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RankScore {
    /// `n`.
    pub rank: usize,
    /// `sum |y - y_hat|^2 / sum |y|^2` over the validation clips, simulated from rest.
    pub validation_error: f64,
    /// Spectral radius of the realised `A` before [`stabilise`].
    pub radius_before: f64,
    /// Spectral radius of the stabilised `A`.
    pub radius: f64,
    /// Eigenvalues moved by [`stabilise`] (a complex pair counts 2).
    pub moved: usize,
}

/// An identified model in the clips' units, with the scores of the ranks tried.
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicModel {
    /// `A`, `(n, n)`, spectral radius at most `rho_max`.
    pub a: DMatrix<f64>,
    /// `B`, `(n, m)`.
    pub b: DMatrix<f64>,
    /// `C`, `(p, n)`.
    pub c: DMatrix<f64>,
    /// `D`, `(p, m)`.
    pub d: DMatrix<f64>,
    /// `n`, the chosen rank.
    pub rank: usize,
    /// The scores of ranks `0..=` the largest tried, in order.
    pub scores: Vec<RankScore>,
    /// Singular values of the (scaled) Hankel matrix `H0`, largest first.
    pub hankel_singular_values: Vec<f64>,
    /// Spectral radius of `a`.
    pub spectral_radius: f64,
    /// True when no validation clip was given and the ranks were scored on the training clips.
    pub validated_on_training: bool,
    /// The model identified at every rank scored, `0..=` the largest tried (index = rank), in
    /// the clips' units: each a rank-`r` ERA realisation, stabilised, with `B`, `D` re-fitted
    /// (steps 2-4 at that fixed rank; entry `rank` is `(a, b, c, d)`). The level-of-detail
    /// curve: what a runtime with fewer states gets, each re-identified at its rank.
    pub ranks: Vec<StateSpace>,
}

/// A state-space model `(A, B, C, D)`, shapes `(n, n)`, `(n, m)`, `(p, n)`, `(p, m)`.
#[derive(Clone, Debug, PartialEq)]
pub struct StateSpace {
    pub a: DMatrix<f64>,
    pub b: DMatrix<f64>,
    pub c: DMatrix<f64>,
    pub d: DMatrix<f64>,
}

impl StateSpace {
    /// `n`.
    pub fn rank(&self) -> usize {
        self.a.nrows()
    }

    /// The runtime form (see [`DynamicModel::to_controller`]).
    pub fn to_controller(
        &self,
        dt: f64,
        input: DynamicInput,
        outputs: Vec<ChannelRef>,
    ) -> Result<DynamicController, FitError> {
        if outputs.len() != self.c.nrows() {
            return Err(FitError::Shape {
                what: "dynamic controller output channels".into(),
                expected: self.c.nrows(),
                found: outputs.len(),
            });
        }
        let rows = |m: &DMatrix<f64>| m.transpose().as_slice().to_vec();
        Ok(DynamicController {
            dt,
            input,
            outputs,
            states: self.rank(),
            a: rows(&self.a),
            b: rows(&self.b),
            c: rows(&self.c),
            d: rows(&self.d),
        })
    }
}

impl DynamicModel {
    /// The Markov parameter `Y_k` (`D` for `k = 0`, `C A^(k-1) B` after), shape `(p, m)`.
    pub fn markov(&self, k: usize) -> DMatrix<f64> {
        markov(&self.a, &self.b, &self.c, &self.d, k)
    }

    /// The outputs from rest for inputs `u`, shape `(T, m)`; returns `(T, p)`.
    pub fn simulate(&self, u: &[f64]) -> Vec<f64> {
        simulate(&self.a, &self.b, &self.c, &self.d, u)
    }

    /// The runtime form for a rig: outputs `o` go to `outputs[o]`; `dt` the clips' frame time,
    /// `input` how their `u` was made.
    pub fn to_controller(
        &self,
        dt: f64,
        input: DynamicInput,
        outputs: Vec<ChannelRef>,
    ) -> Result<DynamicController, FitError> {
        StateSpace { a: self.a.clone(), b: self.b.clone(), c: self.c.clone(), d: self.d.clone() }
            .to_controller(dt, input, outputs)
    }
}

/// `Y_k` of `(A, B, C, D)`: `D` for `k = 0`, `C A^(k-1) B` after.
pub fn markov(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
    k: usize,
) -> DMatrix<f64> {
    if k == 0 {
        return d.clone();
    }
    let mut x = b.clone();
    for _ in 1..k {
        x = a * x;
    }
    c * x
}

/// Simulates `(A, B, C, D)` from `x[0] = 0`: inputs `(T, m)`, outputs `(T, p)`.
pub fn simulate(
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
    u: &[f64],
) -> Vec<f64> {
    let (n, m, p) = (a.nrows(), d.ncols(), d.nrows());
    let frames = u.len().checked_div(m).unwrap_or(0);
    let mut y = vec![0.0; frames * p];
    let mut x = nalgebra::DVector::<f64>::zeros(n);
    for t in 0..frames {
        let ut = nalgebra::DVector::from_column_slice(&u[t * m..(t + 1) * m]);
        let yt = c * &x + d * &ut;
        y[t * p..(t + 1) * p].copy_from_slice(yt.as_slice());
        x = a * &x + b * &ut;
    }
    y
}

/// Moves every eigenvalue of `a` with modulus above `rho_max` radially to `rho_max` on the real
/// Schur form (see the module doc, step 3); returns the new matrix and the number of eigenvalues
/// moved. The result is real and its spectral radius is at most `rho_max` (up to rounding, which
/// the final check removes by scaling the whole matrix).
pub fn stabilise(a: &DMatrix<f64>, rho_max: f64) -> (DMatrix<f64>, usize) {
    let n = a.nrows();
    if n == 0 {
        return (a.clone(), 0);
    }
    // Eigenvalues already at `rho_max` (to rounding) are left alone.
    let limit = rho_max * (1.0 + 1e-10);
    let mut moved = 0;
    let mut out = match nalgebra::Schur::try_new(a.clone(), f64::EPSILON, 1000 * n.max(10)) {
        Some(s) => {
            let (q, mut t) = s.unpack();
            let mut i = 0;
            while i < n {
                let pair = i + 1 < n
                    && t[(i + 1, i)].abs()
                        > f64::EPSILON * (t[(i, i)].abs() + t[(i + 1, i + 1)].abs());
                if pair {
                    let (p, r, s, u) = (t[(i, i)], t[(i, i + 1)], t[(i + 1, i)], t[(i + 1, i + 1)]);
                    let (tr, det) = (p + u, p * u - r * s);
                    let disc = 0.25 * tr * tr - det;
                    let modulus =
                        if disc < 0.0 { det.sqrt() } else { (0.5 * tr).abs() + disc.sqrt() };
                    if modulus > limit {
                        let f = rho_max / modulus;
                        for (y, x) in [(i, i), (i, i + 1), (i + 1, i), (i + 1, i + 1)] {
                            t[(y, x)] *= f;
                        }
                        moved += 2;
                    }
                    i += 2;
                } else {
                    if t[(i, i)].abs() > limit {
                        t[(i, i)] = rho_max * t[(i, i)].signum();
                        moved += 1;
                    }
                    i += 1;
                }
            }
            &q * t * q.transpose()
        }
        None => {
            let norm = a.clone().singular_values().max();
            if norm > rho_max {
                moved = n;
                a * (rho_max / norm)
            } else {
                a.clone()
            }
        }
    };
    let rho = spectral_radius(n, out.transpose().as_slice());
    if rho > rho_max {
        out *= rho_max / rho;
    }
    (out, moved)
}

fn check_clips(clips: &[Clip], m: usize, p: usize, what: &'static str) -> Result<(), FitError> {
    for (k, clip) in clips.iter().enumerate() {
        if clip.u.len() % m != 0 {
            return Err(FitError::Shape {
                what: format!("{what} {k}: input values (frames x {m} inputs)"),
                expected: clip.u.len() / m * m,
                found: clip.u.len(),
            });
        }
        let frames = clip.u.len() / m;
        if clip.y.len() != frames * p {
            return Err(FitError::Shape {
                what: format!("{what} {k}: output values ({frames} frames x {p} outputs)"),
                expected: frames * p,
                found: clip.y.len(),
            });
        }
        if let Some(i) = clip.u.iter().position(|x| !x.is_finite()) {
            return Err(FitError::Input {
                what,
                reason: format!("clip {k}, frame {}: input {} is not finite", i / m, i % m),
            });
        }
        if let Some(i) = clip.y.iter().position(|x| !x.is_finite()) {
            return Err(FitError::Input {
                what,
                reason: format!("clip {k}, frame {}: output {} is not finite", i / p, i % p),
            });
        }
    }
    Ok(())
}

/// RMS per column of the `(T, w)` arrays chosen by `pick`, 1 where a column is 0.
fn column_rms(clips: &[Clip], w: usize, pick: fn(&Clip) -> &[f64]) -> Vec<f64> {
    let mut sum = vec![0.0; w];
    let mut count = 0usize;
    for clip in clips {
        let v = pick(clip);
        for row in v.chunks_exact(w) {
            for (s, x) in sum.iter_mut().zip(row) {
                *s += x * x;
            }
        }
        count += v.len() / w;
    }
    sum.iter()
        .map(|s| {
            let r = (s / count.max(1) as f64).sqrt();
            if r > 0.0 && r.is_finite() {
                r
            } else {
                1.0
            }
        })
        .collect()
}

fn scaled(clips: &[Clip], su: &[f64], sy: &[f64]) -> Vec<Clip> {
    let scale = |v: &[f64], s: &[f64]| -> Vec<f64> {
        v.chunks_exact(s.len()).flat_map(|row| row.iter().zip(s).map(|(x, s)| x / s)).collect()
    };
    clips.iter().map(|c| Clip { u: scale(&c.u, su), y: scale(&c.y, sy), w: c.w.clone() }).collect()
}

/// Solves `(G + ridge * tr(G) / N * I) X = R` by Cholesky; `what` names the system in errors.
fn ridge_solve(
    mut g: DMatrix<f64>,
    r: &DMatrix<f64>,
    ridge: f64,
    what: &str,
) -> Result<DMatrix<f64>, FitError> {
    let n = g.nrows();
    let lambda = ridge * (g.trace() / n.max(1) as f64).max(f64::MIN_POSITIVE);
    for i in 0..n {
        g[(i, i)] += lambda;
    }
    match g.cholesky() {
        Some(ch) => Ok(ch.solve(r)),
        None => Err(FitError::Diverged(format!("{what}: the normal equations are not positive"))),
    }
}

/// Rows gathered before each `G += Phi^T Phi` update.
const CHUNK: usize = 256;

/// Step 1: `Y_0..Y_L` (each `(p, m)`) from the scaled training clips.
fn markov_estimate(
    clips: &[Clip],
    m: usize,
    p: usize,
    l: usize,
    q: usize,
    ridge: f64,
) -> Result<Vec<DMatrix<f64>>, FitError> {
    let cols = m * (l + 1) + q * (m + p);
    let rows: usize = clips.iter().map(|c| (c.u.len() / m).saturating_sub(l + q)).sum();
    if rows < cols {
        return Err(FitError::TooFewExamples {
            what: "dynamic identification: frames at least horizon + past into a clip",
            needed: cols,
            found: rows,
        });
    }
    let mut g = DMatrix::<f64>::zeros(cols, cols);
    let mut r = DMatrix::<f64>::zeros(cols, p);
    let mut phi = DMatrix::<f64>::zeros(CHUNK, cols);
    let mut target = DMatrix::<f64>::zeros(CHUNK, p);
    let mut fill = 0;
    let flush = |phi: &DMatrix<f64>,
                 target: &DMatrix<f64>,
                 fill: usize,
                 g: &mut DMatrix<f64>,
                 r: &mut DMatrix<f64>| {
        let ph = phi.rows(0, fill);
        g.gemm_tr(1.0, &ph, &ph, 1.0);
        r.gemm_tr(1.0, &ph, &target.rows(0, fill), 1.0);
    };
    for clip in clips {
        let frames = clip.u.len() / m;
        for t in (l + q)..frames {
            let sw = clip.weight(t).sqrt();
            for k in 0..=l {
                for j in 0..m {
                    phi[(fill, k * m + j)] = sw * clip.u[(t - k) * m + j];
                }
            }
            for i in 1..=q {
                let s = t - l - i;
                let base = m * (l + 1) + (i - 1) * (m + p);
                for j in 0..m {
                    phi[(fill, base + j)] = sw * clip.u[s * m + j];
                }
                for o in 0..p {
                    phi[(fill, base + m + o)] = sw * clip.y[s * p + o];
                }
            }
            for o in 0..p {
                target[(fill, o)] = sw * clip.y[t * p + o];
            }
            fill += 1;
            if fill == CHUNK {
                flush(&phi, &target, fill, &mut g, &mut r);
                fill = 0;
            }
        }
    }
    if fill > 0 {
        flush(&phi, &target, fill, &mut g, &mut r);
    }
    let theta = ridge_solve(g, &r, ridge, "dynamic identification: Markov parameters")?;
    Ok((0..=l).map(|k| DMatrix::from_fn(p, m, |o, j| theta[(k * m + j, o)])).collect())
}

/// Step 4: `B` and `D` by least squares given `A` and `C`, on the scaled training clips.
///
/// The unknowns are `vec(B)` (column `i * m + j`, `nb = n m` of them) and `vec(D)` (column
/// `nb + o * m + j`). Output `o` at frame `t` has the regressor row `[Z[o, :], e_o (x) u[t]]`
/// with `Z = C W[t]` (`W[t]`, `(n, nb)`: column `i * m + j` is the state of `(A, e_i)` driven by
/// `u_j`). The normal equations are assembled blockwise rather than from the `p` rows:
/// `G_BB += Z^T Z`, block `o` of `G_BD += Z[o, :]^T u^T`, every diagonal block of `G_DD += u u^T`
/// (the same for all `o`), `r_B += Z^T y[t]`, `r_D[o] += y_o[t] u`: the same matrix as summing
/// the rows' outer products, at `p nb^2` per frame instead of `p (nb + p m)^2`.
fn refit_input_weights(
    clips: &[Clip],
    a: &DMatrix<f64>,
    c: &DMatrix<f64>,
    m: usize,
    ridge: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), FitError> {
    let (n, p) = (a.nrows(), c.nrows());
    let nb = n * m;
    let cols = nb + p * m;
    let mut gbb = DMatrix::<f64>::zeros(nb, nb);
    let mut gbd = DMatrix::<f64>::zeros(nb, p * m);
    let mut uu = DMatrix::<f64>::zeros(m, m);
    let mut rb = DMatrix::<f64>::zeros(nb, 1);
    let mut rd = DMatrix::<f64>::zeros(p * m, 1);
    // Frames gathered per block update: `zs` stacks `Z` of `rows_per` frames, `(rows_per p, nb)`.
    let rows_per = CHUNK.div_ceil(p).max(1);
    let mut zs = DMatrix::<f64>::zeros(rows_per * p, nb);
    let mut ys = DMatrix::<f64>::zeros(rows_per * p, 1);
    let mut us = DMatrix::<f64>::zeros(rows_per, m);
    for clip in clips {
        let frames = clip.u.len() / m;
        let mut w = DMatrix::<f64>::zeros(n, nb);
        let mut fill = 0;
        for t in 0..frames {
            let ut = &clip.u[t * m..(t + 1) * m];
            let yt = &clip.y[t * p..(t + 1) * p];
            let (wt, sw) = (clip.weight(t), clip.weight(t).sqrt());
            if nb > 0 {
                let z = c * &w;
                zs.rows_mut(fill * p, p).copy_from(&(&z * sw));
                for o in 0..p {
                    ys[(fill * p + o, 0)] = sw * yt[o];
                    // Block o of G_BD: Z[o, :]^T u^T.
                    let mut blk = gbd.columns_mut(o * m, m);
                    for (j, &uj) in ut.iter().enumerate() {
                        if uj != 0.0 {
                            let zo = z.row(o);
                            let mut col = blk.column_mut(j);
                            let uw = uj * wt;
                            for (g, &zv) in col.iter_mut().zip(zo.iter()) {
                                *g += zv * uw;
                            }
                        }
                    }
                }
            }
            for (j, &uj) in ut.iter().enumerate() {
                us[(fill, j)] = sw * uj;
            }
            for o in 0..p {
                for j in 0..m {
                    rd[(o * m + j, 0)] += wt * yt[o] * ut[j];
                }
            }
            fill += 1;
            if fill == rows_per || t + 1 == frames {
                if nb > 0 {
                    let z = zs.rows(0, fill * p);
                    gbb.gemm_tr(1.0, &z, &z, 1.0);
                    rb.gemm_tr(1.0, &z, &ys.rows(0, fill * p), 1.0);
                }
                let u = us.rows(0, fill);
                uu.gemm_tr(1.0, &u, &u, 1.0);
                fill = 0;
            }
            if n > 0 {
                w = a * &w;
                for i in 0..n {
                    for j in 0..m {
                        w[(i, i * m + j)] += ut[j];
                    }
                }
            }
        }
    }
    let mut g = DMatrix::<f64>::zeros(cols, cols);
    g.view_mut((0, 0), (nb, nb)).copy_from(&gbb);
    g.view_mut((0, nb), (nb, p * m)).copy_from(&gbd);
    g.view_mut((nb, 0), (p * m, nb)).copy_from(&gbd.transpose());
    for o in 0..p {
        g.view_mut((nb + o * m, nb + o * m), (m, m)).copy_from(&uu);
    }
    let mut r = DMatrix::<f64>::zeros(cols, 1);
    r.view_mut((0, 0), (nb, 1)).copy_from(&rb);
    r.view_mut((nb, 0), (p * m, 1)).copy_from(&rd);
    let theta = ridge_solve(g, &r, ridge, "dynamic identification: refit of B and D")?;
    let b = DMatrix::from_fn(n, m, |i, j| theta[(i * m + j, 0)]);
    let d = DMatrix::from_fn(p, m, |o, j| theta[(nb + o * m + j, 0)]);
    Ok((b, d))
}

/// Refinement: `C` and `D` by least squares given `A` and `B`, on the scaled training clips
/// (`y[t] = [C D] [x[t]; u[t]]`, the states `x` simulated from rest).
fn refit_output_weights(
    clips: &[Clip],
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    p: usize,
    ridge: f64,
) -> Result<(DMatrix<f64>, DMatrix<f64>), FitError> {
    let (n, m) = (a.nrows(), b.ncols());
    let cols = n + m;
    let mut g = DMatrix::<f64>::zeros(cols, cols);
    let mut r = DMatrix::<f64>::zeros(cols, p);
    let mut phi = DMatrix::<f64>::zeros(CHUNK, cols);
    let mut target = DMatrix::<f64>::zeros(CHUNK, p);
    for clip in clips {
        let frames = clip.u.len() / m;
        let mut x = nalgebra::DVector::<f64>::zeros(n);
        let mut fill = 0;
        for t in 0..frames {
            let ut = &clip.u[t * m..(t + 1) * m];
            let sw = clip.weight(t).sqrt();
            for i in 0..n {
                phi[(fill, i)] = sw * x[i];
            }
            for j in 0..m {
                phi[(fill, n + j)] = sw * ut[j];
            }
            for o in 0..p {
                target[(fill, o)] = sw * clip.y[t * p + o];
            }
            fill += 1;
            if fill == CHUNK || t + 1 == frames {
                let ph = phi.rows(0, fill);
                g.gemm_tr(1.0, &ph, &ph, 1.0);
                r.gemm_tr(1.0, &ph, &target.rows(0, fill), 1.0);
                fill = 0;
            }
            if n > 0 {
                x = a * &x + b * nalgebra::DVector::from_column_slice(ut);
            }
        }
    }
    let theta = ridge_solve(g, &r, ridge, "dynamic identification: refit of C and D")?;
    let c = DMatrix::from_fn(p, n, |o, i| theta[(i, o)]);
    let d = DMatrix::from_fn(p, m, |o, j| theta[(n + j, o)]);
    Ok((c, d))
}

/// `sum |y - y_hat|^2 / sum |y|^2` over `clips`, simulated from rest.
fn normalised_error(
    clips: &[Clip],
    a: &DMatrix<f64>,
    b: &DMatrix<f64>,
    c: &DMatrix<f64>,
    d: &DMatrix<f64>,
) -> f64 {
    let (mut err, mut energy) = (0.0, 0.0);
    for clip in clips {
        let yh = simulate(a, b, c, d, &clip.u);
        let p = c.nrows();
        for (i, (y, h)) in clip.y.iter().zip(&yh).enumerate() {
            let w = clip.weight(i / p.max(1));
            err += w * (y - h) * (y - h);
            energy += w * y * y;
        }
    }
    let e = err / energy.max(f64::MIN_POSITIVE);
    if e.is_finite() {
        e
    } else {
        f64::INFINITY
    }
}

/// Identifies a stable low-rank model `u -> y` from `train` (and chooses its rank on
/// `validation`, or on `train` when that is empty); `m` inputs, `p` outputs. See the module doc
/// for the method (Markov parameters by least squares, ERA, stabilisation, refit, rank choice).
pub fn identify(
    train: &[Clip],
    validation: &[Clip],
    m: usize,
    p: usize,
    cfg: &DynamicConfig,
) -> Result<DynamicModel, FitError> {
    identify_with_metric(train, validation, m, p, cfg, None)
}

/// [`identify`] with the outputs weighed by the metric `metric` (`(p, p)`, symmetric positive
/// semi-definite) instead of per-channel RMS: with `M + eps I = R^T R` (Cholesky, `eps = 1e-3
/// tr(M) / p` so that channels without effect keep a small weight), the model is identified on
/// `y' = R y / s` (`s` one scale for all, the RMS of `R y`), every error then being
/// `|y - y_hat|_M`, and mapped back (`C = s R^-1 C'`, `D = s R^-1 D'`).
pub fn identify_with_metric(
    train: &[Clip],
    validation: &[Clip],
    m: usize,
    p: usize,
    cfg: &DynamicConfig,
    metric: Option<&DMatrix<f64>>,
) -> Result<DynamicModel, FitError> {
    cfg.validate()?;
    if m == 0 || p == 0 {
        return Err(FitError::Shape {
            what: "dynamic identification: inputs and outputs per frame (at least 1)".into(),
            expected: 1,
            found: m.min(p),
        });
    }
    if train.is_empty() {
        return Err(FitError::TooFewExamples {
            what: "dynamic identification: training clips",
            needed: 1,
            found: 0,
        });
    }
    check_clips(train, m, p, "dynamic training clip")?;
    check_clips(validation, m, p, "dynamic validation clip")?;
    // The output map `R` (identity without a metric) and its inverse.
    let (r_out, r_inv) = match metric {
        None => (None, None),
        Some(mm) => {
            if mm.nrows() != p || mm.ncols() != p || mm.iter().any(|v| !v.is_finite()) {
                return Err(FitError::Shape {
                    what: "dynamic identification: output metric (p x p, finite)".into(),
                    expected: p * p,
                    found: mm.len(),
                });
            }
            let mut g = (mm + mm.transpose()) * 0.5;
            let eps = 1e-3 * (g.trace() / p as f64).max(f64::MIN_POSITIVE);
            for i in 0..p {
                g[(i, i)] += eps;
            }
            let Some(ch) = g.cholesky() else {
                return Err(FitError::Diverged("dynamic identification: output metric".into()));
            };
            let r = ch.l().transpose();
            let Some(ri) = r.clone().try_inverse() else {
                return Err(FitError::Diverged("dynamic identification: output metric".into()));
            };
            (Some(r), Some(ri))
        }
    };
    let mapped = |clips: &[Clip]| -> Vec<Clip> {
        match &r_out {
            None => clips.to_vec(),
            Some(r) => clips
                .iter()
                .map(|c| {
                    let frames = c.y.len() / p;
                    let y = DMatrix::from_column_slice(p, frames, &c.y);
                    Clip { u: c.u.clone(), y: (r * y).as_slice().to_vec(), w: c.w.clone() }
                })
                .collect(),
        }
    };
    let (train_m, val_m) = (mapped(train), mapped(validation));
    let (train, validation) = (&train_m[..], &val_m[..]);
    let su = column_rms(train, m, |c| &c.u);
    let sy = if r_out.is_some() {
        // One scale for every output: keeps the metric.
        let rms = column_rms(train, p, |c| &c.y);
        let all = (rms.iter().map(|x| x * x).sum::<f64>() / p as f64).sqrt();
        vec![if all > 0.0 && all.is_finite() { all } else { 1.0 }; p]
    } else {
        column_rms(train, p, |c| &c.y)
    };
    let train_s = scaled(train, &su, &sy);
    let validated_on_training = validation.is_empty();
    let val_s = if validated_on_training { train_s.clone() } else { scaled(validation, &su, &sy) };

    let l = cfg.horizon;
    let y = markov_estimate(&train_s, m, p, l, cfg.past, cfg.ridge)?;
    let (r, s) = (l / 2, l - l / 2);
    let h0 =
        DMatrix::from_fn(r * p, s * m, |row, col| y[row / p + col / m + 1][(row % p, col % m)]);
    let h1 =
        DMatrix::from_fn(r * p, s * m, |row, col| y[row / p + col / m + 2][(row % p, col % m)]);
    let svd = h0.svd(true, true);
    let (uu, vt) = match (svd.u.as_ref(), svd.v_t.as_ref()) {
        (Some(u), Some(v)) => (u, v),
        _ => return Err(FitError::Diverged("dynamic identification: Hankel SVD".into())),
    };
    let sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    let s0 = sv.first().copied().unwrap_or(0.0);
    let significant = sv.iter().take_while(|&&x| x > 1e-12 * s0 && x > 0.0).count();
    let top = cfg.max_rank.min(significant);

    struct Candidate {
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
    }
    let mut candidates = Vec::with_capacity(top + 1);
    let mut scores = Vec::with_capacity(top + 1);
    for n in 0..=top {
        let sq: Vec<f64> = sv[..n].iter().map(|x| x.sqrt()).collect();
        let un = uu.columns(0, n);
        let vn = vt.rows(0, n);
        let core = un.transpose() * &h1 * vn.transpose();
        let a0 = DMatrix::from_fn(n, n, |i, j| core[(i, j)] / (sq[i] * sq[j]));
        let c = DMatrix::from_fn(p, n, |o, i| un[(o, i)] * sq[i]);
        let radius_before = spectral_radius(n, a0.transpose().as_slice());
        let (a, moved) = stabilise(&a0, cfg.rho_max);
        let radius = spectral_radius(n, a.transpose().as_slice());
        let (mut b, mut d) = refit_input_weights(&train_s, &a, &c, m, cfg.ridge)?;
        let mut c = c;
        if n > 0 {
            for _ in 0..cfg.refine {
                (c, _) = refit_output_weights(&train_s, &a, &b, p, cfg.ridge)?;
                (b, d) = refit_input_weights(&train_s, &a, &c, m, cfg.ridge)?;
            }
        }
        let validation_error = normalised_error(&val_s, &a, &b, &c, &d);
        scores.push(RankScore { rank: n, validation_error, radius_before, radius, moved });
        candidates.push(Candidate { a, b, c, d });
    }
    let best = scores.iter().map(|s| s.validation_error).fold(f64::INFINITY, f64::min);
    if !best.is_finite() {
        return Err(FitError::Diverged(
            "dynamic identification: every rank's validation error".into(),
        ));
    }
    let rank =
        scores.iter().position(|s| s.validation_error <= best + cfg.rank_tolerance).unwrap_or(0);
    // Back to the clips' units: u = diag(su) u_s, y = diag(sy) y_s.
    let ranks: Vec<StateSpace> = candidates
        .into_iter()
        .map(|Candidate { a, b, c, d }| {
            let n = a.nrows();
            let mut c = DMatrix::from_fn(p, n, |o, i| c[(o, i)] * sy[o]);
            let mut d = DMatrix::from_fn(p, m, |o, j| d[(o, j)] * sy[o] / su[j]);
            if let Some(ri) = &r_inv {
                c = ri * c;
                d = ri * d;
            }
            StateSpace { b: DMatrix::from_fn(n, m, |i, j| b[(i, j)] / su[j]), c, d, a }
        })
        .collect();
    let StateSpace { a, b, c, d } = ranks[rank].clone();
    let radius = spectral_radius(rank, a.transpose().as_slice());
    if !(radius < 1.0) || [&a, &b, &c, &d].iter().any(|x| x.iter().any(|v| !v.is_finite())) {
        return Err(FitError::Diverged(format!(
            "dynamic identification: rank {rank} model (spectral radius {radius})"
        )));
    }
    Ok(DynamicModel {
        a,
        b,
        c,
        d,
        rank,
        scores,
        hankel_singular_values: sv,
        spectral_radius: radius,
        validated_on_training,
        ranks,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    struct Sys {
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
    }

    impl Sys {
        fn markov(&self, k: usize) -> DMatrix<f64> {
            markov(&self.a, &self.b, &self.c, &self.d, k)
        }
        fn simulate(&self, u: &[f64]) -> Vec<f64> {
            simulate(&self.a, &self.b, &self.c, &self.d, u)
        }
    }

    fn uniform(rng: &mut ChaCha8Rng) -> f64 {
        2.0 * rng.random::<f64>() - 1.0
    }

    /// `A = T L T^-1`, `L` block diagonal with the complex pairs `(modulus, angle)` and the real
    /// eigenvalues; `T`, `B`, `C`, `D` random.
    fn system(seed: u64, pairs: &[(f64, f64)], real: &[f64], m: usize, p: usize) -> Sys {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = 2 * pairs.len() + real.len();
        let mut l = DMatrix::<f64>::zeros(n, n);
        let mut i = 0;
        for &(r, w) in pairs {
            l[(i, i)] = r * w.cos();
            l[(i, i + 1)] = -r * w.sin();
            l[(i + 1, i)] = r * w.sin();
            l[(i + 1, i + 1)] = r * w.cos();
            i += 2;
        }
        for &x in real {
            l[(i, i)] = x;
            i += 1;
        }
        let t =
            DMatrix::<f64>::identity(n, n) + DMatrix::from_fn(n, n, |_, _| 0.4 * uniform(&mut rng));
        let a = &t * l * t.clone().try_inverse().unwrap();
        let b = DMatrix::from_fn(n, m, |_, _| uniform(&mut rng));
        let c = DMatrix::from_fn(p, n, |_, _| uniform(&mut rng));
        let d = DMatrix::from_fn(p, m, |_, _| uniform(&mut rng));
        Sys { a, b, c, d }
    }

    fn white(rng: &mut ChaCha8Rng, frames: usize, m: usize) -> Vec<f64> {
        (0..frames * m).map(|_| uniform(rng)).collect()
    }

    /// Three sines per input, random frequencies (0.01 to 0.3 rad per frame) and phases.
    fn smooth(rng: &mut ChaCha8Rng, frames: usize, m: usize) -> Vec<f64> {
        let waves: Vec<[f64; 2]> = (0..3 * m)
            .map(|_| [0.01 + 0.29 * rng.random::<f64>(), 6.3 * rng.random::<f64>()])
            .collect();
        (0..frames * m)
            .map(|i| {
                let (t, j) = ((i / m) as f64, i % m);
                waves[3 * j..3 * j + 3].iter().map(|[w, ph]| (w * t + ph).sin()).sum::<f64>() / 3.0
            })
            .collect()
    }

    /// A clip of `sys` driven by `u`, outputs plus uniform noise of `noise` times their RMS.
    fn clip(sys: &Sys, u: Vec<f64>, noise: f64, rng: &mut ChaCha8Rng) -> Clip {
        let mut y = sys.simulate(&u);
        let rms = (y.iter().map(|v| v * v).sum::<f64>() / y.len() as f64).sqrt();
        for v in &mut y {
            *v += noise * rms * uniform(rng);
        }
        Clip { u, y, w: Vec::new() }
    }

    /// White-noise and smooth training clips, and one of each for validation.
    fn clips(sys: &Sys, seed: u64, frames: usize, noise: f64) -> (Vec<Clip>, Vec<Clip>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let m = sys.d.ncols();
        let mut train = Vec::new();
        for k in 0..5 {
            let u = if k < 3 { white(&mut rng, frames, m) } else { smooth(&mut rng, frames, m) };
            train.push(clip(sys, u, noise, &mut rng));
        }
        let val = vec![
            clip(sys, white(&mut rng, frames, m), noise, &mut rng),
            clip(sys, smooth(&mut rng, frames, m), noise, &mut rng),
        ];
        (train, val)
    }

    fn eigen_moduli(a: &DMatrix<f64>) -> Vec<f64> {
        if a.nrows() == 0 {
            return Vec::new();
        }
        let mut v: Vec<f64> = a.complex_eigenvalues().iter().map(|z| z.norm()).collect();
        v.sort_by(|x, y| y.total_cmp(x));
        v
    }

    /// The vertex metric, frame weights and output-error refinement keep an exact
    /// identification exact: the same known system as (a), identified with a dense output
    /// metric, random frame weights in [1, 10] and 3 refinement rounds, has the true rank and
    /// its Markov parameters to 1e-6 relative.
    #[test]
    fn metric_weights_and_refinement_identify_a_known_system() {
        let sys = system(7, &[(0.7, 0.8)], &[0.9, -0.5], 2, 3);
        let (mut train, mut val) = clips(&sys, 11, 400, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for c in train.iter_mut().chain(val.iter_mut()) {
            c.w = (0..c.u.len() / 2).map(|_| rng.random_range(1.0..10.0)).collect();
        }
        let l = DMatrix::from_fn(
            3,
            3,
            |i, j| if i >= j { 1.0 + (i + 2 * j) as f64 * 0.3 } else { 0.0 },
        );
        let metric = &l * l.transpose();
        let cfg = DynamicConfig {
            output_weight: OutputWeight::Vertex,
            refine: 3,
            after_stop_weight: 4.0,
            ..DynamicConfig::default()
        };
        let model = identify_with_metric(&train, &val, 2, 3, &cfg, Some(&metric)).unwrap();
        assert_eq!(model.rank, 4, "scores {:?}", model.scores);
        let scale = (0..60).map(|k| sys.markov(k).norm()).fold(0.0, f64::max);
        for k in 0..60 {
            let err = (model.markov(k) - sys.markov(k)).norm() / scale;
            assert!(err < 1e-6, "Markov parameter {k}: relative error {err}");
        }
        // The new keys stay out of a default config's JSON, and are written when set.
        let text = serde_json::to_string(&DynamicConfig::default()).unwrap();
        assert!(
            !text.contains("output_weight")
                && !text.contains("refine")
                && !text.contains("after_stop")
        );
        let text = serde_json::to_string(&cfg).unwrap();
        assert!(text.contains("\"output_weight\":\"vertex\"") && text.contains("\"refine\":3"));
        let bad = DynamicConfig { after_stop_weight: 0.0, ..DynamicConfig::default() };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("controller.dynamic.after_stop_weight"));
    }

    /// (a) A known stable system (spectral radius 0.9, n = 4, m = 2, p = 3), noise-free white
    /// and smooth inputs: the true rank, its Markov parameters and the outputs of a fresh clip
    /// to 1e-6 relative.
    #[test]
    fn known_system_is_identified_to_1e6() {
        let sys = system(7, &[(0.7, 0.8)], &[0.9, -0.5], 2, 3);
        assert!((eigen_moduli(&sys.a)[0] - 0.9).abs() < 1e-12);
        let (train, val) = clips(&sys, 11, 400, 0.0);
        let model = identify(&train, &val, 2, 3, &DynamicConfig::default()).unwrap();
        assert_eq!(model.rank, 4, "scores {:?}", model.scores);
        assert!((model.spectral_radius - 0.9).abs() < 1e-6, "radius {}", model.spectral_radius);
        let scale = (0..60).map(|k| sys.markov(k).norm()).fold(0.0, f64::max);
        let mut worst = 0.0f64;
        for k in 0..60 {
            let err = (model.markov(k) - sys.markov(k)).norm() / scale;
            assert!(err < 1e-6, "Markov parameter {k}: relative error {err}");
            worst = worst.max(err);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let u: Vec<f64> = white(&mut rng, 500, 2)
            .iter()
            .zip(smooth(&mut rng, 500, 2))
            .map(|(a, b)| 0.5 * a + b)
            .collect();
        let (want, got) = (sys.simulate(&u), model.simulate(&u));
        let err = want.iter().zip(&got).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt()
            / want.iter().map(|a| a * a).sum::<f64>().sqrt();
        assert!(err < 1e-6, "fresh clip: relative output error {err}");
        eprintln!(
            "Markov parameters 0..60: worst relative error {worst:.1e}; fresh clip {err:.1e}"
        );
    }

    /// (b) Unstable and marginal true systems, with and without noise, still give a model whose
    /// spectral radius is at most `rho_max` at every rank tried.
    #[test]
    fn unstable_and_marginal_systems_give_stable_models() {
        let cfg = DynamicConfig::default();
        let cases = [
            (system(3, &[(0.8, 1.1)], &[1.03, 0.3], 2, 3), 0.0),
            (system(4, &[(0.6, 0.5)], &[1.0, 0.5], 2, 3), 0.0),
            (system(3, &[(0.8, 1.1)], &[1.03, 0.3], 2, 3), 0.02),
            (system(5, &[(1.01, 0.2)], &[0.7], 2, 2), 0.05),
        ];
        let mut exercised = 0;
        for (case, (sys, noise)) in cases.iter().enumerate() {
            let (train, val) = clips(sys, 20 + case as u64, 200, *noise);
            let (m, p) = (sys.d.ncols(), sys.d.nrows());
            let model = identify(&train, &val, m, p, &cfg).unwrap();
            let rho = eigen_moduli(&model.a).first().copied().unwrap_or(0.0);
            assert!(rho <= cfg.rho_max * (1.0 + 1e-12), "case {case}: radius {rho}");
            assert!(model.spectral_radius <= cfg.rho_max * (1.0 + 1e-12));
            for s in &model.scores {
                assert!(s.radius <= cfg.rho_max * (1.0 + 1e-12), "case {case}: {s:?}");
                if s.radius_before > cfg.rho_max {
                    assert!(s.moved > 0, "case {case}: {s:?}");
                    exercised += 1;
                }
            }
            if *noise == 0.0 {
                // Noise-free: the realisation at the true rank has the true (unstable) radius.
                let true_radius = eigen_moduli(&sys.a)[0];
                let s = &model.scores[4];
                assert!((s.radius_before - true_radius).abs() < 1e-6, "case {case}: {s:?}");
            }
        }
        assert!(exercised >= 2, "the stabilisation was not exercised");
    }

    /// `stabilise` moves only the eigenvalues outside `rho_max`, radially (a complex pair keeps
    /// its angle), and the matrix stays real.
    #[test]
    fn stabilise_moves_only_the_unstable_eigenvalues_radially() {
        let sys = system(9, &[(1.2, 0.7), (0.8, 2.0)], &[-1.5, 0.5, 0.99], 1, 1);
        let (a, moved) = stabilise(&sys.a, 0.995);
        assert_eq!(moved, 3);
        let mut got: Vec<(f64, f64)> =
            a.complex_eigenvalues().iter().map(|z| (z.norm(), z.arg().abs())).collect();
        got.sort_by(|x, y| y.0.total_cmp(&x.0).then(y.1.total_cmp(&x.1)));
        let want = [
            (0.995, std::f64::consts::PI),
            (0.995, 0.7),
            (0.995, 0.7),
            (0.99, 0.0),
            (0.8, 2.0),
            (0.8, 2.0),
            (0.5, 0.0),
        ];
        for (g, w) in got.iter().zip(&want) {
            assert!((g.0 - w.0).abs() < 1e-9 && (g.1 - w.1).abs() < 1e-9, "{got:?} vs {want:?}");
        }
        // Already stable: unchanged (to rounding).
        let (b, none) = stabilise(&a, 0.995);
        assert_eq!(none, 0);
        assert!((b - &a).norm() < 1e-12 * a.norm());
    }

    /// (c) A model identified from noisy pose/velocity clips stays bounded on adversarial
    /// inputs over 20,000 frames: a step to each DOF's limit and a sine at each DOF's limits at
    /// the fastest frequency the frame rate carries (period 4 frames).
    #[test]
    fn identified_model_stays_bounded_on_adversarial_inputs() {
        let (dofs, dt) = (2, 1.0 / 30.0);
        let limits = [(-1.0, 1.5), (0.0, 2.0)];
        let input = DynamicInput::PoseVelocity;
        let dof = |joint, (lower, upper)| rig::Dof {
            joint,
            channel: rig::Channel::RotateX,
            lower,
            upper,
        };
        let skeleton = rig::Skeleton::chain(
            &[("a", [0.0; 3]), ("b", [1.0, 0.0, 0.0])],
            vec![dof(0, limits[0]), dof(1, limits[1])],
        );
        let m = input.width(&skeleton);
        let sys = system(13, &[(0.97, 0.3), (0.9, 1.0)], &[], m, 2);
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let make = |rng: &mut ChaCha8Rng| {
            let s = smooth(rng, 400, dofs);
            let poses: Vec<f64> = s
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    let (lo, hi) = limits[i % dofs];
                    0.5 * (lo + hi) + 0.5 * (hi - lo) * v
                })
                .collect();
            clip(&sys, input.clip_inputs(&skeleton, &poses, dt).unwrap(), 0.05, rng)
        };
        let train: Vec<Clip> = (0..5).map(|_| make(&mut rng)).collect();
        let val = vec![make(&mut rng)];
        let model = identify(&train, &val, m, 2, &DynamicConfig::default()).unwrap();
        let frames = 20_000;
        // Row sums of |Y_k| over the clip's length: |y_o[t]| <= sum_k |Y_k[o, :]|_1 max |u|.
        let mut gain = [0.0; 2];
        let mut x = model.b.clone();
        for k in 0..frames {
            let y = if k == 0 { model.d.clone() } else { &model.c * &x };
            if k > 0 {
                x = &model.a * x;
            }
            for o in 0..2 {
                gain[o] += y.row(o).iter().map(|v| v.abs()).sum::<f64>();
            }
        }
        for d in 0..dofs {
            let (lo, hi) = limits[d];
            let step = |t: usize, limit: f64| if t >= 10 { limit } else { 0.0 };
            let sine = |t: usize| {
                0.5 * (lo + hi) + 0.5 * (hi - lo) * (0.5 * std::f64::consts::PI * t as f64).sin()
            };
            let shapes: [&dyn Fn(usize) -> f64; 3] = [&|t| step(t, hi), &|t| step(t, lo), &sine];
            for (which, shape) in shapes.iter().enumerate() {
                let mut poses = vec![0.0; frames * dofs];
                for t in 0..frames {
                    poses[t * dofs + d] = shape(t);
                }
                let u = input.clip_inputs(&skeleton, &poses, dt).unwrap();
                let umax = u.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                let y = model.simulate(&u);
                assert!(y.iter().all(|v| v.is_finite()), "DOF {d} input {which}: not finite");
                for o in 0..2 {
                    let max = |r: std::ops::Range<usize>| {
                        r.map(|t| y[t * 2 + o].abs()).fold(0.0f64, f64::max)
                    };
                    let (first, last) = (max(0..frames / 2), max(frames / 2..frames));
                    assert!(
                        first.max(last) <= gain[o] * umax * (1.0 + 1e-9),
                        "DOF {d} input {which} output {o}: {} above the bound {}",
                        first.max(last),
                        gain[o] * umax
                    );
                    assert!(
                        last <= first * (1.0 + 1e-6) + 1e-12,
                        "DOF {d} input {which} output {o}: grows ({first} then {last})"
                    );
                }
            }
        }
    }

    /// (d) On noise-free data the rank chosen on the validation clips is the true one, and the
    /// rank below it is worse than the tolerance (so the choice is not by default).
    #[test]
    fn rank_selection_picks_the_true_rank() {
        let cfg = DynamicConfig { max_rank: 6, ..DynamicConfig::default() };
        let cases = [
            (system(31, &[(0.6, 0.9)], &[0.8], 2, 2), 3),
            (system(32, &[], &[0.85, -0.4], 1, 2), 2),
            (system(33, &[(0.95, 0.2), (0.7, 1.7)], &[0.3], 2, 3), 5),
        ];
        for (sys, n) in &cases {
            let (train, val) = clips(sys, 40 + *n as u64, 400, 0.0);
            let (m, p) = (sys.d.ncols(), sys.d.nrows());
            let model = identify(&train, &val, m, p, &cfg).unwrap();
            assert_eq!(model.rank, *n, "scores {:?}", model.scores);
            assert!(model.scores[*n].validation_error < 1e-12, "{:?}", model.scores[*n]);
            assert!(model.scores[*n - 1].validation_error > cfg.rank_tolerance);
            assert!(!model.validated_on_training);
        }
    }

    #[test]
    fn to_controller_is_row_major_and_validates() {
        let sys = system(51, &[], &[0.5, 0.2], 2, 2);
        let (train, _) = clips(&sys, 52, 200, 0.0);
        let model = identify(&train, &[], 2, 2, &DynamicConfig::default()).unwrap();
        assert!(model.validated_on_training);
        let outputs =
            vec![ChannelRef { helper: 0, channel: 1 }, ChannelRef { helper: 0, channel: 5 }];
        let g = model.to_controller(1.0 / 30.0, DynamicInput::Velocity, outputs).unwrap();
        let n = model.rank;
        assert_eq!(g.states, n);
        for i in 0..n {
            for j in 0..n {
                assert_eq!(g.a[i * n + j], model.a[(i, j)]);
            }
            assert_eq!(g.b[i * 2 + 1], model.b[(i, 1)]);
        }
        assert_eq!(g.c[n + 1], model.c[(1, 1)]);
        assert_eq!(g.d[1], model.d[(0, 1)]);
        g.validate(0, 1, 2).unwrap();
        assert!(model.to_controller(0.1, DynamicInput::Velocity, vec![]).is_err());
    }

    #[test]
    fn bad_clips_are_named() {
        let cfg = DynamicConfig::default();
        let good = Clip { u: vec![0.0; 200], y: vec![0.0; 200], w: Vec::new() };
        let short_y = Clip { u: vec![0.0; 200], y: vec![0.0; 199], w: Vec::new() };
        match identify(&[good.clone(), short_y], &[], 2, 2, &cfg) {
            Err(FitError::Shape { what, .. }) => {
                assert!(what.contains("training clip 1"), "{what}")
            }
            other => panic!("{other:?}"),
        }
        let mut nan = good.clone();
        nan.y[7] = f64::NAN;
        let e = identify(std::slice::from_ref(&good), &[nan], 2, 2, &cfg).unwrap_err();
        assert_eq!(
            e.to_string(),
            "invalid dynamic validation clip: clip 0, frame 3: output 1 is not finite"
        );
        let e = identify(&[good], &[], 2, 2, &cfg).unwrap_err();
        assert!(matches!(e, FitError::TooFewExamples { .. }), "{e}");
        assert!(identify(&[], &[], 2, 2, &cfg).is_err());
    }

    #[test]
    fn validate_names_the_dotted_key() {
        let cfg = DynamicConfig::default();
        cfg.validate().unwrap();
        assert!(cfg.is_default());
        let key = |f: &dyn Fn(&mut DynamicConfig)| {
            let mut c = DynamicConfig::default();
            f(&mut c);
            match c.validate() {
                Err(FitError::Config { field, .. }) => field,
                other => panic!("{other:?}"),
            }
        };
        assert_eq!(key(&|c| c.horizon = 1), "controller.dynamic.horizon");
        assert_eq!(key(&|c| c.past = 0), "controller.dynamic.past");
        assert_eq!(key(&|c| c.max_rank = 0), "controller.dynamic.max_rank");
        assert_eq!(key(&|c| c.rho_max = 1.0), "controller.dynamic.rho_max");
        assert_eq!(key(&|c| c.rho_max = f64::NAN), "controller.dynamic.rho_max");
        assert_eq!(key(&|c| c.ridge = 0.0), "controller.dynamic.ridge");
        assert_eq!(key(&|c| c.rank_tolerance = -1.0), "controller.dynamic.rank_tolerance");
        let c: DynamicConfig =
            serde_json::from_str(r#"{"enabled": true, "input": "velocity"}"#).unwrap();
        assert!(c.enabled && c.input == DynamicInput::Velocity && !c.is_default());
        assert!(serde_json::from_str::<DynamicConfig>(r#"{"rank": 3}"#).is_err());
    }
}
