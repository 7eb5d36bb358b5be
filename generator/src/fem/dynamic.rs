//! One implicit (backward) Euler step of the co-rotational FEM with a lumped mass and Rayleigh
//! damping: the dynamic examples of issue #18 (after Mukai & Kuriyama 2016, "Efficient dynamic
//! skinning with low-rank helper bone controllers").
//!
//! With time step `h`, the state `(x0, v0)` and the bones posed for the end of the step (the
//! Dirichlet nodes at their new positions `S_j X`), backward Euler (Baraff & Witkin 1998, "Large
//! steps in cloth simulation") seeks the free positions `x1` with
//!
//! `M (x1 - x0 - h v0) / h^2 = f(x1) - C v1`, `v1 = (x1 - x0) / h`,
//!
//! where `f` is the co-rotational elastic force of [`crate::fem::element`] (with the virtual
//! muscles' rest-shape change and the volume guard, as in the quasi-static solve; Müller & Gross
//! 2004, Sifakis & Barbic 2012), `M` the lumped mass (each element's `rho_e V_e` split equally over
//! its 4 nodes, `rho_e` its material's density) and `C = alpha M + beta K'(x1)` Rayleigh damping
//! with `K'` the warped stiffness `sum_e R_e K_e R_e^T` at `x1`'s rotations. The damping force of
//! element `e` is that stiffness applied to the nodes' velocities: with `D = sum_a v1_a g_a^T`,
//! `f_a = -beta V R (2 mu sym(R^T D) + lambda tr(R^T D) I) g_a` (the linear part of the element
//! force at fixed `R`; every node's velocity counts, the bone-driven ones `(S_j X - x0) / h` too).
//!
//! The residual on the free nodes, `r(x) = f(x) - beta K'(x) v(x) - M [(x - x0 - h v0) / h^2 +
//! alpha (x - x0) / h]`, is driven to zero from the predictor `x0 + h v0` by the iteration of
//! [`crate::fem::solve`] with the mass added to its matrix:
//! `A = (1 / h^2 + alpha / h) M + (1 + beta / h) K'_FF` (or the projected tangent with `newton`;
//! plus the guard's positive semi-definite part), `x_F += A^-1 r_F`. `M` is positive, so `A` is
//! positive definite even for a free body with no Dirichlet node. The fixed point is the exact
//! step (the rotation's derivative is left out of `A`, not out of `r`). Converged when
//! `|r_F| <= tolerance |r_0|`, `r_0` the residual at the predictor, or below the round-off floor
//! `1e-12 force_scale`; a predictor already there is the step, with 0 iterations.
//!
//! As `M -> 0` (and no damping) the residual is the quasi-static `f(x)`, so the step lands on
//! the quasi-static equilibrium of the pose. With no Dirichlet node, every internal force sums to
//! zero over the nodes (elastic, guard and damping forces of an element are invariant to
//! translation), and so does the matrix's action on a translation but for the mass term; hence
//! each iterate's residual sums to zero (to round-off) and the step conserves linear momentum,
//! `sum m v1 = sum m v0 / (1 + alpha h)` (exactly `sum m v0` without mass damping). Backward
//! Euler does not conserve angular momentum or energy (it damps numerically, more at larger
//! `omega h`).
//!
//! Set-up ([`DynamicModel::new`]: the masses and the matrix's diagonal positions) is split from
//! the step ([`step`]), which takes a [`DynamicWorkspace`] and allocates nothing.
use crate::config::Materials;
use crate::fem::element::deformation_gradient;
use crate::fem::model::{FemModel, Region, NONE};
use crate::fem::solve::{assemble_matrix, count_inverted, force_pass, pose_boundary};
use faer::dyn_stack::MemBuffer;
use nalgebra::{Isometry3, Matrix3, Rotation3, Vector3};
use rig::ExampleStatus;

/// Why the dynamic model could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum DynamicSetupError {
    #[error("density of element {element} is {density} kg/m^3: it must be finite and > 0")]
    Density { element: usize, density: f64 },
    #[error("{len} element densities for {elements} elements")]
    DensityCount { len: usize, elements: usize },
}

/// The lumped mass of one [`FemModel`], set up once.
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicModel {
    /// Lumped node mass `m_n = sum_{e containing n} rho_e V_e / 4` (kg), shape `(N,)`.
    pub mass: Vec<f64>,
    /// Position of the diagonal entry `(r, r)` in the value array of `K_FF`'s pattern, shape
    /// `(3F,)`.
    diag: Vec<usize>,
}

/// Per-element densities of `model` from its regions' materials (`materials.near_bone.density`,
/// `muscle.density`, `fat.density`), shape `(T,)`.
pub fn element_densities(model: &FemModel, mat: &Materials) -> Vec<f64> {
    model
        .region
        .iter()
        .map(|r| match r {
            Region::NearBone => mat.near_bone.density,
            Region::Muscle(_) => mat.muscle.density,
            Region::Fat => mat.fat.density,
        })
        .collect()
}

impl DynamicModel {
    /// Lumps the mass of `model` with densities `density` (kg/m^3, shape `(T,)`).
    pub fn new(model: &FemModel, density: &[f64]) -> Result<DynamicModel, DynamicSetupError> {
        if density.len() != model.tets.len() {
            return Err(DynamicSetupError::DensityCount {
                len: density.len(),
                elements: model.tets.len(),
            });
        }
        let mut mass = vec![0.0; model.node_count()];
        for (e, t) in model.tets.iter().enumerate() {
            let rho = density[e];
            if !(rho > 0.0 && rho.is_finite()) {
                return Err(DynamicSetupError::Density { element: e, density: rho });
            }
            let m = rho * model.elements[e].volume / 4.0;
            for &v in t {
                mass[v as usize] += m;
            }
        }
        let diag = model.diag_pos.iter().map(|&p| p as usize).collect();
        Ok(DynamicModel { mass, diag })
    }

    /// [`DynamicModel::new`] with the densities of `mat`'s materials ([`element_densities`]).
    pub fn from_materials(
        model: &FemModel,
        mat: &Materials,
    ) -> Result<DynamicModel, DynamicSetupError> {
        DynamicModel::new(model, &element_densities(model, mat))
    }

    /// Total linear momentum `sum_n m_n v_n` of velocities `v` (shape `(N,)`).
    pub fn momentum(&self, v: &[Vector3<f64>]) -> Vector3<f64> {
        self.mass.iter().zip(v).map(|(m, v)| v * *m).sum()
    }

    /// Total mass (kg).
    pub fn total_mass(&self) -> f64 {
        self.mass.iter().sum()
    }
}

/// Settings of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepSettings {
    /// Time step `h` (s), `1 / fps`.
    pub h: f64,
    /// Mass-proportional Rayleigh damping `alpha` (1/s).
    pub alpha: f64,
    /// Stiffness-proportional Rayleigh damping `beta` (s).
    pub beta: f64,
    /// Converged when `|r_F| <= tolerance |r_0|` (see the module doc).
    pub tolerance: f64,
    pub max_iterations: u32,
    /// Newton with the projected exact tangent instead of the warped stiffness.
    pub newton: bool,
}

/// The dynamic state (positions and velocities) and per-worker scratch of one [`FemModel`].
pub struct DynamicWorkspace {
    /// Node positions, shape `(N,)`: `x0` on entry to [`step`], `x1` on exit.
    pub x: Vec<Vector3<f64>>,
    /// Node velocities, shape `(N,)`: `v0` on entry, `v1 = (x1 - x0) / h` on exit (the
    /// Dirichlet nodes' too).
    pub v: Vec<Vector3<f64>>,
    x0: Vec<Vector3<f64>>,
    rot: Vec<Rotation3<f64>>,
    gm: Vec<[Vector3<f64>; 4]>,
    force: Vec<Vector3<f64>>,
    values: Vec<f64>,
    lvals: Vec<f64>,
    rhs: Vec<f64>,
    mem: MemBuffer,
}

impl std::fmt::Debug for DynamicWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DynamicWorkspace").field("nodes", &self.x.len()).finish_non_exhaustive()
    }
}

impl DynamicWorkspace {
    /// A workspace at rest in the bind shape.
    pub fn new(model: &FemModel) -> DynamicWorkspace {
        DynamicWorkspace {
            x: model.rest.clone(),
            v: vec![Vector3::zeros(); model.rest.len()],
            x0: model.rest.clone(),
            rot: vec![Rotation3::identity(); model.tets.len()],
            gm: model.elements.iter().map(|e| e.g).collect(),
            force: vec![Vector3::zeros(); model.rest.len()],
            values: vec![0.0; model.nnz()],
            lvals: vec![0.0; model.symbolic.len_val()],
            rhs: vec![0.0; 3 * model.free_count],
            mem: MemBuffer::new(model.solve_scratch()),
        }
    }

    /// Sets the state: positions `x` and velocities `v` (shape `(N,)` each; e.g. a quasi-static
    /// solution at rest). Panics if the lengths differ from the model's node count.
    pub fn set_state(&mut self, x: &[Vector3<f64>], v: &[Vector3<f64>]) {
        self.x.copy_from_slice(x);
        self.v.copy_from_slice(v);
    }
}

/// Adds the stiffness-proportional damping forces `-beta K'_e v_e` of every element at the
/// rotations `rot` (velocities `(x - x0) / h`) to `force` (see the module doc).
#[allow(clippy::too_many_arguments)]
fn add_damping_forces(
    model: &FemModel,
    x: &[Vector3<f64>],
    x0: &[Vector3<f64>],
    gm: &[[Vector3<f64>; 4]],
    rot: &[Rotation3<f64>],
    beta_over_h: f64,
    force: &mut [Vector3<f64>],
) {
    for (e, t) in model.tets.iter().enumerate() {
        let u: [Vector3<f64>; 4] = std::array::from_fn(|a| {
            let n = t[a] as usize;
            (x[n] - x0[n]) * beta_over_h
        });
        let out = damping_element(&model.elements[e], &gm[e], &rot[e], &u);
        for a in 0..4 {
            force[t[a] as usize] += out[a];
        }
    }
}

/// `-K'_e u` for the element's warped stiffness `R K R^T` (the blocks of
/// [`crate::fem::element::stiffness`]) applied to the nodal vector `u`, without forming it:
/// `-V R (2 mu sym(R^T D) + lambda tr(R^T D) I) g_a`, `D = sum_b u_b g_b^T`.
#[inline]
fn damping_element(
    el: &crate::fem::element::ElementRest,
    g: &[Vector3<f64>; 4],
    r: &Rotation3<f64>,
    u: &[Vector3<f64>; 4],
) -> [Vector3<f64>; 4] {
    let d = deformation_gradient(g, u);
    let rd = r.matrix().transpose() * d;
    let sym = (rd + rd.transpose()) * 0.5;
    let stress = sym * (2.0 * el.mu) + Matrix3::identity() * (el.lambda * rd.trace());
    let p = r.matrix() * stress * el.volume;
    std::array::from_fn(|a| -(p * g[a]))
}

/// One backward-Euler step (Baraff & Witkin 1998) of the co-rotational FEM (Müller & Gross 2004;
/// Sifakis & Barbic 2012) with lumped mass and Rayleigh damping: see the module doc.
///
/// `ws.x`, `ws.v` hold the state at the start of the step and the state at its end on exit;
/// `bones` (`S_j`, shape `(J,)`) and `a_inv` (shape `(M,)`) are the pose at the end of the step.
/// The status's `residual` is `|r_F| / |r_0|`. Allocates nothing.
pub fn step(
    model: &FemModel,
    dynm: &DynamicModel,
    ws: &mut DynamicWorkspace,
    bones: &[Isometry3<f64>],
    a_inv: &[Matrix3<f64>],
    s: StepSettings,
) -> ExampleStatus {
    let h = s.h;
    let cm = 1.0 / (h * h) + s.alpha / h;
    let ck = 1.0 + s.beta / h;
    ws.x0.copy_from_slice(&ws.x);
    pose_boundary(model, &mut ws.x, &mut ws.gm, bones, a_inv);
    for (n, fi) in model.free_index.iter().enumerate() {
        if *fi != NONE {
            ws.x[n] = ws.x0[n] + ws.v[n] * h;
        }
    }
    let floor = 1e-12 * model.force_scale;
    let mut r0 = 0.0;
    let mut iterations = 0u32;
    let (residual, converged) = loop {
        force_pass(model, &ws.x, &ws.gm, &mut ws.rot, &mut ws.force);
        if s.beta != 0.0 {
            add_damping_forces(model, &ws.x, &ws.x0, &ws.gm, &ws.rot, s.beta / h, &mut ws.force);
        }
        // The residual of the free nodes, into `rhs`.
        let mut norm2 = 0.0;
        for (n, fi) in model.free_index.iter().enumerate() {
            if *fi != NONE {
                let m = dynm.mass[n];
                let dx = ws.x[n] - ws.x0[n];
                let r = ws.force[n] - ((dx - ws.v[n] * h) / (h * h) + dx * (s.alpha / h)) * m;
                model.set_free_vector(&mut ws.rhs, *fi, &r);
                norm2 += r.norm_squared();
            }
        }
        let norm = norm2.sqrt();
        if iterations == 0 {
            r0 = norm;
        }
        if !norm.is_finite() {
            break (norm, false);
        }
        let rel = if r0 > 0.0 { norm / r0 } else { 0.0 };
        if norm <= floor || rel <= s.tolerance {
            break (rel, true);
        }
        if iterations >= s.max_iterations {
            break (rel, false);
        }
        assemble_matrix(model, &ws.x, &ws.gm, &ws.rot, s.newton, &mut ws.values);
        if ck != 1.0 {
            ws.values.iter_mut().for_each(|v| *v *= ck);
        }
        for (n, fi) in model.free_index.iter().enumerate() {
            if *fi != NONE {
                let o = 3 * *fi as usize;
                let m = cm * dynm.mass[n];
                for i in 0..3 {
                    ws.values[dynm.diag[o + i]] += m;
                }
            }
        }
        if !model.factor_solve(&ws.values, &mut ws.lvals, &mut ws.mem, &mut ws.rhs) {
            break (rel, false);
        }
        for (n, &fi) in model.free_index.iter().enumerate() {
            if fi != NONE {
                ws.x[n] += model.free_vector(&ws.rhs, fi);
            }
        }
        iterations += 1;
    };
    for n in 0..ws.x.len() {
        ws.v[n] = (ws.x[n] - ws.x0[n]) / h;
    }
    ExampleStatus { converged, residual, iterations, inverted: count_inverted(model, &ws.x) }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fem::element::{stiffness, ElementRest};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The matrix-free damping force is `-K'_e u` with the blocks of `element::stiffness`
    /// (muscle-modified gradients and a random rotation).
    #[test]
    fn damping_force_is_the_warped_stiffness_times_velocity() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let rest = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.1, 0.0),
            Vector3::new(0.2, 0.9, 0.1),
            Vector3::new(0.1, 0.2, 1.1),
        ];
        let el = ElementRest::new(&rest, 5000.0, 0.45).unwrap();
        for _ in 0..10 {
            let a = Matrix3::from_fn(|i, j| {
                (if i == j { 1.0 } else { 0.0 }) + 0.2 * (rng.random::<f64>() - 0.5)
            });
            let g: [Vector3<f64>; 4] = std::array::from_fn(|k| a * el.g[k]);
            let r = Rotation3::from_scaled_axis(Vector3::from_fn(|_, _| rng.random::<f64>() * 2.0));
            let u: [Vector3<f64>; 4] =
                std::array::from_fn(|_| Vector3::from_fn(|_, _| rng.random::<f64>() - 0.5));
            let mut k = [[Matrix3::zeros(); 4]; 4];
            stiffness(&el, &g, &r, &mut k);
            let got = damping_element(&el, &g, &r, &u);
            let scale = k.iter().flatten().map(|m| m.norm()).fold(0.0, f64::max);
            for a in 0..4 {
                let want: Vector3<f64> = -(0..4).map(|b| k[a][b] * u[b]).sum::<Vector3<f64>>();
                assert!((got[a] - want).norm() <= 1e-12 * scale, "{} vs {}", got[a], want);
            }
        }
    }
}
