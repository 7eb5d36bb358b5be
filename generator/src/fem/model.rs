//! The FEM model of one tet mesh, set up once: element rest data and materials, Dirichlet
//! nodes (inside bone capsules or in the fixed top slab), muscle membership, the sparsity
//! pattern of the free-free stiffness (one triangle, CSC, its unknowns in the fill-reducing AMD
//! order, so each factorisation reads the assembled values as they are), each element's scatter
//! positions and the symbolic Cholesky factorisation.
use crate::asset::Asset;
use crate::config::Materials;
use crate::fem::element::ElementRest;
use crate::tetgen::TetMesh;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::SymmetricOrdering;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, SymbolicCholesky, SymbolicCholeskyRaw,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use nalgebra::Vector3;

/// Sentinel for "no entry" / "not free".
pub const NONE: u32 = u32::MAX;

/// Tissue region of an element.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Region {
    NearBone,
    Muscle(u16),
    Fat,
}

/// Why the model could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum ModelSetupError {
    #[error("element {element} is degenerate or inverted in the rest shape")]
    DegenerateElement { element: usize },
    #[error("no node is fixed: the bones contain no mesh nodes")]
    NothingFixed,
    #[error("no free node: every node is inside a bone")]
    NothingFree,
    #[error("element {element} names node {node}, but the mesh has {nodes} nodes")]
    NodeOutOfRange { element: usize, node: u32, nodes: usize },
    #[error("{what} has {len} entries, expected {expected}")]
    LengthMismatch { what: &'static str, len: usize, expected: usize },
    #[error("symbolic factorisation failed: {0}")]
    Symbolic(String),
}

/// The mesh model. Node `n` has rest position `rest[n]`; the first `surface_count` nodes are the
/// surface vertices.
#[derive(Debug)]
pub struct FemModel {
    /// Rest positions, shape `(N,)`.
    pub rest: Vec<Vector3<f64>>,
    /// Elements, shape `(T,)`.
    pub tets: Vec<[u32; 4]>,
    /// Rest data, shape `(T,)`.
    pub elements: Vec<ElementRest>,
    /// Region, shape `(T,)`.
    pub region: Vec<Region>,
    /// Joint that moves node `n` rigidly, or `None` for a free node; shape `(N,)`.
    pub fixed_joint: Vec<Option<u16>>,
    /// Free index of node `n` (its unknowns are `3 f .. 3 f + 3`), or [`NONE`]; shape `(N,)`.
    pub free_index: Vec<u32>,
    /// Number of free nodes `F`.
    pub free_count: usize,
    /// Vertices of the meshed surface (the first nodes): the render surface's `I`, or the
    /// simulation surface's when the render vertices are embedded.
    pub surface_count: usize,
    /// CSC pattern of `K_FF` (`3F x 3F`) in the solver's order: unknown `d` (`3 f + i` of free
    /// node `f`) is row and column `dof_pos[d]`, and only the triangle `side` is stored.
    pub col_ptr: Vec<usize>,
    pub row_idx: Vec<usize>,
    /// The triangle of the pattern: the one the numeric factorisation reads.
    pub side: Side,
    /// Row (and column) of unknown `d` in the solver's matrix: the fill-reducing (AMD) order;
    /// shape `(3F,)`. Right-hand sides and solutions are laid out in it too.
    pub dof_pos: Vec<u32>,
    /// Position of the diagonal entry of unknown `d` in the value array; shape `(3F,)`.
    pub diag_pos: Vec<u32>,
    /// Per element, per block `(a, b)` and entry `(i, j)`: position in the value array or
    /// [`NONE`]; shape `(T, 16 * 9)`, index `(a * 4 + b) * 9 + i * 3 + j`.
    pub scatter: Vec<[u32; 144]>,
    /// Symbolic Cholesky factorisation of the pattern.
    pub symbolic: SymbolicCholesky<usize>,
    /// Force scale of a unit strain, `sqrt(sum_e (V_e (2 mu_e + lambda_e) max_a |g_a|)^2)`: forces
    /// below `1e-12` of it are round-off.
    pub force_scale: f64,
}

impl FemModel {
    /// Sets the model up from a tet mesh of `asset`'s surface.
    pub fn new(
        mesh: &TetMesh,
        asset: &Asset,
        mat: &Materials,
    ) -> Result<FemModel, ModelSetupError> {
        let rest = mesh.nodes.clone();
        let tets = mesh.tets.clone();
        let n = rest.len();
        // Dirichlet nodes.
        let mut fixed_joint = vec![None; n];
        for (i, p) in rest.iter().enumerate() {
            if p.y >= asset.fixed_above {
                fixed_joint[i] = Some(asset.root as u16);
                continue;
            }
            for c in &asset.capsules {
                if c.axis_distance(p) <= c.radius * (1.0 + 1e-9) {
                    fixed_joint[i] = Some(c.joint as u16);
                    break;
                }
            }
        }
        // Only nodes used by some element count.
        let mut used = vec![false; n];
        for t in &tets {
            for &v in t {
                used[v as usize] = true;
            }
        }
        if fixed_joint.iter().all(|f| f.is_none()) {
            return Err(ModelSetupError::NothingFixed);
        }
        if !(0..n).any(|i| fixed_joint[i].is_none() && used[i]) {
            return Err(ModelSetupError::NothingFree);
        }
        // Regions and rest data.
        let mut elements = Vec::with_capacity(tets.len());
        let mut region = Vec::with_capacity(tets.len());
        for (e, t) in tets.iter().enumerate() {
            let x = t.map(|v| rest[v as usize]);
            let c = (x[0] + x[1] + x[2] + x[3]) / 4.0;
            let near = asset
                .capsules
                .iter()
                .any(|cap| cap.axis_distance(&c) <= cap.radius + mat.near_bone_distance);
            let muscle = asset.muscles.iter().position(|m| m.contains(&c));
            let (reg, m) = match (muscle, near) {
                (_, true) => (Region::NearBone, mat.near_bone),
                (Some(k), false) => (Region::Muscle(k as u16), mat.muscle),
                (None, false) => (Region::Fat, mat.fat),
            };
            let mut rest_e = ElementRest::new(&x, m.young, m.poisson)
                .ok_or(ModelSetupError::DegenerateElement { element: e })?;
            // Near bone: its own multiple (`materials.near_bone_guard`, default off): that stiff
            // tissue, next to the Dirichlet nodes, is strongly deformed for a moment whenever the
            // bones step, and guarding it costs iterations (measured in the field's doc).
            let mult = if reg == Region::NearBone { mat.near_bone_guard } else { mat.volume_guard };
            rest_e.guard = mult * (rest_e.lambda + 2.0 * rest_e.mu / 3.0);
            rest_e.guard_below = mat.volume_guard_below;
            elements.push(rest_e);
            region.push(reg);
        }
        FemModel::from_parts(
            rest,
            tets,
            elements,
            region,
            fixed_joint,
            asset.simulation_surface().vertex_count(),
        )
    }

    /// Sets a model up from its element data, for meshes not built from an [`Asset`] (tests, the
    /// free bodies of [`crate::fem::dynamic`]): `rest` `(N,)`, `tets`, `elements` and `region`
    /// `(T,)`, `fixed_joint` `(N,)` (may be all `None`: a free body, whose free-free stiffness
    /// is singular, usable only by a dynamic step); the free indices, the stiffness pattern,
    /// its symbolic factorisation and the force scale as in [`FemModel::new`].
    pub fn from_parts(
        rest: Vec<Vector3<f64>>,
        tets: Vec<[u32; 4]>,
        elements: Vec<ElementRest>,
        region: Vec<Region>,
        fixed_joint: Vec<Option<u16>>,
        surface_count: usize,
    ) -> Result<FemModel, ModelSetupError> {
        let n = rest.len();
        let t_len = tets.len();
        for (what, len, expected) in [
            ("elements", elements.len(), t_len),
            ("region", region.len(), t_len),
            ("fixed_joint", fixed_joint.len(), n),
        ] {
            if len != expected {
                return Err(ModelSetupError::LengthMismatch { what, len, expected });
            }
        }
        let mut used = vec![false; n];
        for (element, t) in tets.iter().enumerate() {
            for &v in t {
                if v as usize >= n {
                    return Err(ModelSetupError::NodeOutOfRange { element, node: v, nodes: n });
                }
                used[v as usize] = true;
            }
        }
        let mut free_index = vec![NONE; n];
        let mut free_count = 0usize;
        for i in 0..n {
            if fixed_joint[i].is_none() && used[i] {
                free_index[i] = free_count as u32;
                free_count += 1;
            }
        }
        if free_count == 0 {
            return Err(ModelSetupError::NothingFree);
        }
        // Pattern: upper-triangle entries (row <= col) of the free-free blocks.
        let dof = 3 * free_count;
        let mut cols: Vec<Vec<usize>> = vec![Vec::new(); dof];
        for t in &tets {
            for &a in t {
                for &b in t {
                    let (fa, fb) = (free_index[a as usize], free_index[b as usize]);
                    if fa == NONE || fb == NONE || fa > fb {
                        continue;
                    }
                    for i in 0..3 {
                        for j in 0..3 {
                            let (r, c) = (3 * fa as usize + i, 3 * fb as usize + j);
                            if r <= c {
                                cols[c].push(r);
                            }
                        }
                    }
                }
            }
        }
        let csc = |cols: &mut [Vec<usize>]| {
            let mut col_ptr = Vec::with_capacity(cols.len() + 1);
            let mut row_idx = Vec::new();
            col_ptr.push(0);
            for c in cols.iter_mut() {
                c.sort_unstable();
                c.dedup();
                row_idx.extend_from_slice(c);
                col_ptr.push(row_idx.len());
            }
            (col_ptr, row_idx)
        };
        let (col_ptr, row_idx) = csc(&mut cols);
        // The fill-reducing order (AMD) of the pattern and the kind of factorisation it suits;
        // the matrix is then assembled in that order, in the triangle that kind's numeric
        // factorisation reads, so that each factorisation takes the assembled values as they
        // are (no permuted copy per factorisation).
        let sym = SymbolicSparseColMatRef::new_checked(dof, dof, &col_ptr, None, &row_idx);
        let amd = factorize_symbolic_cholesky(
            sym,
            Side::Upper,
            SymmetricOrdering::Amd,
            Default::default(),
        )
        .map_err(|e| ModelSetupError::Symbolic(format!("{e:?}")))?;
        let dof_pos: Vec<u32> = match amd.perm() {
            Some(p) => p.arrays().1.iter().map(|&n| n as u32).collect(),
            None => (0..dof as u32).collect(),
        };
        let side = match amd.raw() {
            SymbolicCholeskyRaw::Simplicial(_) => Side::Upper,
            SymbolicCholeskyRaw::Supernodal(_) => Side::Lower,
        };
        drop(amd);
        drop((col_ptr, row_idx));
        // Original upper entry (r, c) -> (row, column) in the reordered matrix's triangle `tri`.
        let place = |r: usize, c: usize, tri: Side| -> (usize, usize) {
            let (a, b) = (dof_pos[r] as usize, dof_pos[c] as usize);
            match tri {
                Side::Upper => (a.min(b), a.max(b)),
                Side::Lower => (a.max(b), a.min(b)),
            }
        };
        let reordered = |tri: Side| {
            let mut pcols: Vec<Vec<usize>> = vec![Vec::new(); dof];
            for (c, rows) in cols.iter().enumerate() {
                for &r in rows {
                    let (pr, pc) = place(r, c, tri);
                    pcols[pc].push(pr);
                }
            }
            csc(&mut pcols)
        };
        // The symbolic analysis of a given order reads the upper triangle, whatever the side;
        // it is forced to the kind AMD's analysis chose (the flop heuristic can choose otherwise
        // without AMD's flop count).
        let upper = reordered(Side::Upper);
        let symbolic = {
            let (up_ptr, up_idx) = &upper;
            let sym = SymbolicSparseColMatRef::new_checked(dof, dof, up_ptr, None, up_idx);
            let params = CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: match side {
                    Side::Upper => SupernodalThreshold::FORCE_SIMPLICIAL,
                    Side::Lower => SupernodalThreshold::FORCE_SUPERNODAL,
                },
                ..Default::default()
            };
            factorize_symbolic_cholesky(sym, Side::Upper, SymmetricOrdering::Identity, params)
                .map_err(|e| ModelSetupError::Symbolic(format!("{e:?}")))?
        };
        let (col_ptr, row_idx) = match side {
            Side::Upper => upper,
            Side::Lower => {
                drop(upper);
                reordered(Side::Lower)
            }
        };
        drop(cols);
        let pos = |r: usize, c: usize| -> u32 {
            let (r, c) = place(r, c, side);
            let s = &row_idx[col_ptr[c]..col_ptr[c + 1]];
            (col_ptr[c] + s.binary_search(&r).expect("entry is in the pattern")) as u32
        };
        let diag_pos: Vec<u32> = (0..dof).map(|d| pos(d, d)).collect();
        let mut scatter = Vec::with_capacity(tets.len());
        for t in &tets {
            let mut s = [NONE; 144];
            for a in 0..4 {
                for b in 0..4 {
                    let (fa, fb) = (free_index[t[a] as usize], free_index[t[b] as usize]);
                    if fa == NONE || fb == NONE || fa > fb {
                        continue;
                    }
                    for i in 0..3 {
                        for j in 0..3 {
                            let (r, c) = (3 * fa as usize + i, 3 * fb as usize + j);
                            if r <= c {
                                s[(a * 4 + b) * 9 + i * 3 + j] = pos(r, c);
                            }
                        }
                    }
                }
            }
            scatter.push(s);
        }
        let force_scale = elements
            .iter()
            .map(|e| {
                (e.volume
                    * (2.0 * e.mu + e.lambda)
                    * e.g.iter().map(|g| g.norm()).fold(0.0, f64::max))
                .powi(2)
            })
            .sum::<f64>()
            .sqrt();
        Ok(FemModel {
            force_scale,
            rest,
            tets,
            elements,
            region,
            fixed_joint,
            free_index,
            free_count,
            surface_count,
            col_ptr,
            row_idx,
            side,
            dof_pos,
            diag_pos,
            scatter,
            symbolic,
        })
    }

    /// Number of nodes `N`.
    pub fn node_count(&self) -> usize {
        self.rest.len()
    }
    /// Non-zeros of the stored triangle (`side`) of `K_FF`.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// Free node `f`'s three unknowns in `v`, a right-hand side or solution of shape `(3F,)` in
    /// the solver's order ([`FemModel::dof_pos`]).
    #[inline]
    pub fn free_vector(&self, v: &[f64], f: u32) -> Vector3<f64> {
        let o = 3 * f as usize;
        let at = |i: usize| v[self.dof_pos[o + i] as usize];
        Vector3::new(at(0), at(1), at(2))
    }

    /// Writes free node `f`'s three unknowns into `v` (shape `(3F,)`, the solver's order).
    #[inline]
    pub fn set_free_vector(&self, v: &mut [f64], f: u32, x: &Vector3<f64>) {
        let o = 3 * f as usize;
        for i in 0..3 {
            v[self.dof_pos[o + i] as usize] = x[i];
        }
    }

    /// The scratch [`FemModel::factor_solve`] needs (for a [`MemBuffer`]).
    pub fn solve_scratch(&self) -> StackReq {
        let par = Par::Seq;
        StackReq::any_of(&[
            self.symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()),
            self.symbolic.solve_in_place_scratch::<f64>(1, par),
        ])
    }

    /// Factors the assembled `K_FF` (`values`, in the pattern's triangle `side` and the solver's
    /// order) into `lvals` (shape `symbolic.len_val()`) with the model's symbolic factorisation,
    /// then solves `K_FF x = rhs` in place (`rhs`: shape `(3F,)`, the solver's order). `false`
    /// if the matrix is not positive definite (`rhs` is then unchanged). Allocates nothing:
    /// `mem` is the solver workspace's scratch (at least [`FemModel::solve_scratch`]).
    pub fn factor_solve(
        &self,
        values: &[f64],
        lvals: &mut [f64],
        mem: &mut MemBuffer,
        rhs: &mut [f64],
    ) -> bool {
        let dof = 3 * self.free_count;
        let sym =
            SymbolicSparseColMatRef::new_checked(dof, dof, &self.col_ptr, None, &self.row_idx);
        let factored = self.symbolic.factorize_numeric_llt(
            lvals,
            SparseColMatRef::new(sym, values),
            self.side,
            LltRegularization::default(),
            Par::Seq,
            MemStack::new(mem),
            Default::default(),
        );
        let Ok(llt) = factored else { return false };
        llt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, dof, 1),
            Par::Seq,
            MemStack::new(mem),
        );
        true
    }
}
