//! Quasi-static equilibrium of one pose: the warped-stiffness fixed point.
//!
//! Nodes inside bones are set to `S_j X` (Dirichlet); on the free nodes `F` we seek
//! `f_F(x) = 0`, where `f` sums the element forces of [`crate::fem::element`]. Each iteration
//! takes the rotations `R_e` of the current `F_e`, assembles `K'_FF = sum_e R_e K_e R_e^T`
//! (values only, into the fixed pattern; no allocation), factors it numerically (the symbolic
//! factorisation is the model's) and steps `x_F += K'_FF^-1 f_F`. At a fixed point `f_F = 0`
//! exactly, so the stopping test is on the true residual. The volume guard of
//! [`crate::fem::element::guard_energy`] adds its forces, and the positive semi-definite part
//! of its stiffness to either matrix:
//!
//! `|f_F(x)| <= tolerance * |f_ref|`, with `f_ref` the force on the free nodes when the bones are
//! posed and the flesh is left in its bind shape (a scale of this pose's forces). A pose with
//! `f_ref = 0` (the bind pose) is the bind shape, exactly, with 0 iterations.
//!
//! With `newton`, the matrix is the projected exact tangent of [`crate::fem::element::tangent`]
//! instead (a Newton step); measured on the DragonLeg's grid path it took about as many
//! iterations (5.8 vs 4.9 per pose) at a higher cost per iteration, so the default is off.
//!
//! The workspace carries the previous pose's positions and rotations: consecutive poses along a
//! path warm-start from each other.
use crate::fem::element::{
    deformation_gradient, forces, guard_forces, guard_stiffness, rotation, stiffness, tangent,
};
use crate::fem::model::{FemModel, Region, NONE};
use faer::dyn_stack::MemBuffer;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Vector3};
use rig::ExampleStatus;

/// Per-worker scratch and warm-start state for one [`FemModel`].
pub struct Workspace {
    /// Current node positions, shape `(N,)`.
    pub x: Vec<Vector3<f64>>,
    /// Element rotations (warm start), shape `(T,)`.
    rot: Vec<Rotation3<f64>>,
    /// Muscle-modified gradients `g'`, shape `(T,)`.
    gm: Vec<[Vector3<f64>; 4]>,
    force: Vec<Vector3<f64>>,
    values: Vec<f64>,
    lvals: Vec<f64>,
    rhs: Vec<f64>,
    mem: MemBuffer,
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace").field("nodes", &self.x.len()).finish_non_exhaustive()
    }
}

impl Workspace {
    /// A workspace at the bind shape.
    pub fn new(model: &FemModel) -> Workspace {
        Workspace {
            x: model.rest.clone(),
            rot: vec![Rotation3::identity(); model.tets.len()],
            gm: model.elements.iter().map(|e| e.g).collect(),
            force: vec![Vector3::zeros(); model.rest.len()],
            values: vec![0.0; model.nnz()],
            lvals: vec![0.0; model.symbolic.len_val()],
            rhs: vec![0.0; 3 * model.free_count],
            mem: MemBuffer::new(model.solve_scratch()),
        }
    }

    /// Back to the bind shape (a cold start).
    pub fn reset(&mut self, model: &FemModel) {
        self.x.copy_from_slice(&model.rest);
        self.rot.fill(Rotation3::identity());
    }
}

/// Solver settings of one solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveSettings {
    pub tolerance: f64,
    pub max_iterations: u32,
    /// Newton with the projected exact tangent instead of the warped stiffness.
    pub newton: bool,
}

fn tet_x(x: &[Vector3<f64>], t: &[u32; 4]) -> [Vector3<f64>; 4] {
    [x[t[0] as usize], x[t[1] as usize], x[t[2] as usize], x[t[3] as usize]]
}

/// Elastic forces at `x` with fresh rotations (warm-started from `rot`, updated); returns the
/// norm over the free nodes.
pub(crate) fn force_pass(
    model: &FemModel,
    x: &[Vector3<f64>],
    gm: &[[Vector3<f64>; 4]],
    rot: &mut [Rotation3<f64>],
    force: &mut [Vector3<f64>],
) -> f64 {
    force.fill(Vector3::zeros());
    let mut fe = [Vector3::zeros(); 4];
    for (e, t) in model.tets.iter().enumerate() {
        let xe = tet_x(x, t);
        let f = deformation_gradient(&gm[e], &xe);
        let r = rotation(&f, rot[e]);
        rot[e] = r;
        forces(&model.elements[e], &gm[e], &f, &r, &mut fe);
        guard_forces(&model.elements[e], &gm[e], &f, &mut fe);
        for a in 0..4 {
            force[t[a] as usize] += fe[a];
        }
    }
    let mut s = 0.0;
    for (n, f) in force.iter().enumerate() {
        if model.free_index[n] != NONE {
            s += f.norm_squared();
        }
    }
    s.sqrt()
}

/// The quasi-static co-rotational solve with Dirichlet nodes (Müller & Gross 2004: repeat
/// `R_e <- rot(F_e)`, solve `K'_FF x_F = b_F`; Newton with the projected exact tangent as an
/// option).
///
/// Solves pose `bones` (`S_j`, shape `(J,)`) with muscle rest-shape inverses `a_inv` (shape
/// `(M,)`, identity for a relaxed muscle). `ws.x` holds the warm start on entry and the
/// equilibrium on exit. Allocates nothing.
pub fn solve_pose(
    model: &FemModel,
    ws: &mut Workspace,
    bones: &[Isometry3<f64>],
    a_inv: &[Matrix3<f64>],
    settings: SolveSettings,
) -> ExampleStatus {
    pose_boundary(model, &mut ws.x, &mut ws.gm, bones, a_inv);
    // Reference force: bones posed, flesh in the bind shape.
    let f_ref = {
        let mut s = 0.0;
        let mut fe = [Vector3::zeros(); 4];
        ws.force.fill(Vector3::zeros());
        for (e, t) in model.tets.iter().enumerate() {
            let xe: [Vector3<f64>; 4] = std::array::from_fn(|a| {
                let n = t[a] as usize;
                if model.free_index[n] == NONE {
                    ws.x[n]
                } else {
                    model.rest[n]
                }
            });
            let f = deformation_gradient(&ws.gm[e], &xe);
            // An element with no fixed node is at rest: `F = sum_a X_a (A^-1 g_a)^T = A^-1`
            // (identity outside muscles), symmetric positive definite, whose polar rotation is
            // the identity.
            let at_rest = t.iter().all(|&v| model.free_index[v as usize] != NONE);
            let r = if at_rest { Rotation3::identity() } else { rotation(&f, ws.rot[e]) };
            // Without the volume guard: with the flesh left behind, elements next to the bones
            // can be collapsed or inverted, and the guard's force there would inflate the scale.
            forces(&model.elements[e], &ws.gm[e], &f, &r, &mut fe);
            for a in 0..4 {
                ws.force[t[a] as usize] += fe[a];
            }
        }
        for (n, f) in ws.force.iter().enumerate() {
            if model.free_index[n] != NONE {
                s += f.norm_squared();
            }
        }
        s.sqrt()
    };
    if f_ref <= 1e-12 * model.force_scale {
        for n in 0..model.rest.len() {
            if model.free_index[n] != NONE {
                ws.x[n] = model.rest[n];
            }
        }
        ws.rot.fill(Rotation3::identity());
        return ExampleStatus {
            converged: true,
            residual: 0.0,
            iterations: 0,
            inverted: count_inverted(model, &ws.x),
        };
    }
    let mut iterations = 0u32;
    let (residual, converged) = loop {
        let res = force_pass(model, &ws.x, &ws.gm, &mut ws.rot, &mut ws.force) / f_ref;
        if !res.is_finite() {
            break (res, false);
        }
        if res <= settings.tolerance {
            break (res, true);
        }
        if iterations >= settings.max_iterations {
            break (res, false);
        }
        assemble(model, ws, settings.newton);
        for (n, f) in ws.force.iter().enumerate() {
            let fi = model.free_index[n];
            if fi != NONE {
                model.set_free_vector(&mut ws.rhs, fi, f);
            }
        }
        if !model.factor_solve(&ws.values, &mut ws.lvals, &mut ws.mem, &mut ws.rhs) {
            break (res, false);
        }
        for (n, &fi) in model.free_index.iter().enumerate() {
            if fi != NONE {
                ws.x[n] += model.free_vector(&ws.rhs, fi);
            }
        }
        iterations += 1;
    };
    ExampleStatus { converged, residual, iterations, inverted: count_inverted(model, &ws.x) }
}

/// Sets the Dirichlet nodes of `x` (shape `(N,)`) to `S_j X` for pose `bones` (`(J,)`) and the
/// muscle-modified gradients `gm` (`(T,)`, `g'_a = A^-1 g_a`) for the rest-shape inverses `a_inv`
/// (`(M,)`); a bone at rest (to round-off) keeps its nodes exactly at rest.
pub(crate) fn pose_boundary(
    model: &FemModel,
    x: &mut [Vector3<f64>],
    gm: &mut [[Vector3<f64>; 4]],
    bones: &[Isometry3<f64>],
    a_inv: &[Matrix3<f64>],
) {
    for (n, fj) in model.fixed_joint.iter().enumerate() {
        if let Some(j) = fj {
            let b = &bones[*j as usize];
            // A bone at rest (to round-off) keeps its nodes exactly at rest.
            let at_rest = b.rotation.angle() < 1e-14
                && b.translation.vector.amax() < 1e-14 * (1.0 + model.rest[n].amax());
            x[n] = if at_rest { model.rest[n] } else { (b * Point3::from(model.rest[n])).coords };
        }
    }
    for (e, reg) in model.region.iter().enumerate() {
        let g = &model.elements[e].g;
        gm[e] = match reg {
            Region::Muscle(k) => {
                let a = &a_inv[*k as usize];
                [a * g[0], a * g[1], a * g[2], a * g[3]]
            }
            _ => *g,
        };
    }
}

/// Assembles the solver's matrix at `ws.x` into `ws.values`: the warped stiffness
/// `K'_FF = sum_e R_e K_e R_e^T` with the rotations of the last force pass, or with `newton` the
/// projected exact tangent; plus the positive semi-definite part of the volume guard's stiffness.
fn assemble(model: &FemModel, ws: &mut Workspace, newton: bool) {
    assemble_matrix(model, &ws.x, &ws.gm, &ws.rot, newton, &mut ws.values);
}

/// [`assemble`] on explicit state: the matrix at positions `x` (`(N,)`) with gradients `gm` and
/// rotations `rot` (`(T,)`) into `values` (the model's pattern), overwritten.
pub(crate) fn assemble_matrix(
    model: &FemModel,
    x: &[Vector3<f64>],
    gm: &[[Vector3<f64>; 4]],
    rot: &[Rotation3<f64>],
    newton: bool,
    values: &mut [f64],
) {
    let mut k = [[Matrix3::zeros(); 4]; 4];
    values.fill(0.0);
    for (e, t) in model.tets.iter().enumerate() {
        let el = &model.elements[e];
        if newton {
            let f = deformation_gradient(&gm[e], &tet_x(x, t));
            tangent(el, &gm[e], &f, &rot[e], true, &mut k);
            guard_stiffness(el, &gm[e], &f, false, &mut k);
        } else {
            stiffness(el, &gm[e], &rot[e], &mut k);
            if el.guard > 0.0 {
                let f = deformation_gradient(&gm[e], &tet_x(x, t));
                guard_stiffness(el, &gm[e], &f, false, &mut k);
            }
        }
        let sc = &model.scatter[e];
        for a in 0..4 {
            for b in 0..4 {
                let base = (a * 4 + b) * 9;
                for i in 0..3 {
                    for j in 0..3 {
                        let p = sc[base + i * 3 + j];
                        if p != NONE {
                            values[p as usize] += k[a][b][(i, j)];
                        }
                    }
                }
            }
        }
    }
}

/// Elements with `det F <= 0` at `x`.
pub fn count_inverted(model: &FemModel, x: &[Vector3<f64>]) -> u32 {
    model
        .tets
        .iter()
        .enumerate()
        .filter(|(e, t)| {
            deformation_gradient(&model.elements[*e].g, &tet_x(x, t)).determinant() <= 0.0
        })
        .count() as u32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::GeneratorConfig;
    use faer::Side;
    use nalgebra::{DMatrix, DVector};

    /// The stored values as a dense `K_FF` in the solver's order (both triangles).
    fn stored_dense(model: &FemModel, values: &[f64]) -> DMatrix<f64> {
        let dof = 3 * model.free_count;
        let mut m = DMatrix::<f64>::zeros(dof, dof);
        for c in 0..dof {
            for p in model.col_ptr[c]..model.col_ptr[c + 1] {
                let r = model.row_idx[p];
                match model.side {
                    Side::Upper => assert!(r <= c, "({r}, {c}) is not in the upper triangle"),
                    Side::Lower => assert!(r >= c, "({r}, {c}) is not in the lower triangle"),
                }
                m[(r, c)] = values[p];
                m[(c, r)] = values[p];
            }
        }
        m
    }

    /// `x = K_FF^-1 b` by the model's factorisation, `b` and `x` in the solver's order.
    fn sparse_solve(model: &FemModel, values: &[f64], b: &[f64]) -> Vec<f64> {
        let mut ws = Workspace::new(model);
        let mut x = b.to_vec();
        assert!(
            model.factor_solve(values, &mut ws.lvals, &mut ws.mem, &mut x),
            "positive definite"
        );
        x
    }

    /// The values `assemble_matrix` writes are `K_FF` with unknown `d` at `dof_pos[d]`, in the
    /// triangle `side`, which the factorisation reads as they are (its symbolic has no
    /// permutation of its own): on the coarse DragonLeg (a simplicial factorisation) the solve
    /// laid out through `dof_pos` is the dense solve of `K_FF` built from the element blocks; on
    /// the default one (supernodal) the solve's residual is at round-off.
    #[test]
    fn the_factored_matrix_is_the_assembled_stiffness_in_the_models_order() {
        let mut coarse = GeneratorConfig::default();
        coarse.surface.rings = 19;
        coarse.surface.ring_vertices = 12;
        coarse.meshing.bone_point_spacing = 0.08;
        let mut sides = Vec::new();
        for (cfg, dense) in [(coarse, true), (GeneratorConfig::default(), false)] {
            let prep = crate::generate::prepare(&cfg).unwrap();
            let model = &prep.model;
            assert!(model.symbolic.perm().is_none(), "the factorisation would permute a copy");
            sides.push(model.side);
            let dof = 3 * model.free_count;
            let gm: Vec<_> = model.elements.iter().map(|e| e.g).collect();
            // Rotated elements, so the blocks are not symmetric on their own.
            let rot: Vec<_> = (0..model.tets.len())
                .map(|e| Rotation3::from_scaled_axis(Vector3::new(0.3, -0.2, 0.1 * (e % 7) as f64)))
                .collect();
            let mut values = vec![0.0; model.nnz()];
            assemble_matrix(model, &model.rest, &gm, &rot, false, &mut values);
            let b: Vec<f64> = (0..dof).map(|d| ((d * 37 % 101) as f64 - 50.0) * 1e-3).collect();
            if dense {
                let mut want = DMatrix::<f64>::zeros(dof, dof);
                let mut k = [[Matrix3::zeros(); 4]; 4];
                for (e, t) in model.tets.iter().enumerate() {
                    crate::fem::element::stiffness(&model.elements[e], &gm[e], &rot[e], &mut k);
                    for a in 0..4 {
                        for c in 0..4 {
                            let fa = model.free_index[t[a] as usize];
                            let fc = model.free_index[t[c] as usize];
                            if fa == NONE || fc == NONE {
                                continue;
                            }
                            for i in 0..3 {
                                for j in 0..3 {
                                    want[(3 * fa as usize + i, 3 * fc as usize + j)] +=
                                        k[a][c][(i, j)];
                                }
                            }
                        }
                    }
                }
                let got = stored_dense(model, &values);
                let at = |d: usize| model.dof_pos[d] as usize;
                let scale = want.amax();
                for r in 0..dof {
                    for c in 0..dof {
                        let e = (got[(at(r), at(c))] - want[(r, c)]).abs();
                        assert!(e <= 1e-12 * scale, "K[{r}, {c}]: {e}");
                    }
                    assert_eq!(values[model.diag_pos[r] as usize], want[(r, r)]);
                }
                let placed: Vec<f64> = {
                    let mut v = vec![0.0; dof];
                    for d in 0..dof {
                        v[at(d)] = b[d];
                    }
                    v
                };
                let x = sparse_solve(model, &values, &placed);
                let xd = want.cholesky().unwrap().solve(&DVector::from_vec(b.clone()));
                let err = (0..dof).map(|d| (x[at(d)] - xd[d]).abs()).fold(0.0, f64::max);
                assert!(err <= 1e-9 * xd.amax(), "{err}");
            } else {
                let x = sparse_solve(model, &values, &b);
                // K x by the stored triangle.
                let mut kx = vec![0.0; dof];
                for c in 0..dof {
                    for p in model.col_ptr[c]..model.col_ptr[c + 1] {
                        let r = model.row_idx[p];
                        kx[r] += values[p] * x[c];
                        if r != c {
                            kx[c] += values[p] * x[r];
                        }
                    }
                }
                let res = kx.iter().zip(&b).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max);
                let bmax = b.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(res <= 1e-8 * bmax, "residual {res}");
            }
        }
        assert_eq!(sides, [Side::Upper, Side::Lower], "both kinds of factorisation are checked");
    }
}
