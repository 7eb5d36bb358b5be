//! Skinning weights: per vertex, the exact least-squares solution on the probability simplex
//! with at most `K` non-zeros.
//!
//! # API (used by the controller stage)
//! ```ignore
//! pub fn solve_weights<S: Sample>(
//!     data: &FitData<'_, S>,            // the examples to fit (data.examples, K of them)
//!     transforms: &[Isometry3<f64>],    // (K, B): S_jk of every bone, row k for data.examples[k];
//!                                       // j in 0..J the primaries, J..J+H the helpers
//!     bones: usize,                     // B = J + H
//!     cfg: &WeightConfig,               // influences K (default 4), smoothness (default 0)
//!     previous: Option<&SparseWeights>, // if given, never returns a worse fit than these
//! ) -> Result<WeightSolution, FitError>
//! pub struct WeightSolution { pub weights: SparseWeights, pub vertex_errors: Vec<f64>, pub rmse: f64 }
//! ```
//! `vertex_errors[i] = sum_k |v_ik - sum_j w_ij S_jk u_i|^2` and `rmse` come from the Gram
//! form (cheap; relative rounding ~1e-12 of `sum |v|^2`): use [`crate::report::measure`] for
//! an exact figure.
//!
//! # Method
//! Vertex `i` minimises `f(w) = w^T G w - 2 b^T w` (plus the constant `c = sum_k |v_ik|^2`) with
//! `G_ab = u~^T M_ab u~`, `M_ab = sum_k S_ak^T S_bk` (4x4 moment sums per bone pair, computed
//! once per solve: `O(B^2 K)`), `b_a = u~ . sum_k S_ak^T v_ik` (the only part that streams the
//! examples). These are the normal equations of the weight update of SSDR (Le & Deng 2012:
//! per vertex, the least squares over the examples with the transforms fixed) for Mukai 2015's
//! objective, slide "Constrained Least Square Problem" (non-negative, partition of unity, at
//! most `K` non-zeros per vertex); the Gram form is Dem Bones'. This module assembles them
//! (`WeightSystem`); [`crate::simplex_qp`] solves each vertex's simplex-constrained, `K`-sparse
//! problem exactly (primal active set, backward elimination, the previous support kept as a
//! fallback, so a weight update never raises a vertex's error).
use crate::affine::{to34, T34};
use crate::config::WeightConfig;
use crate::data::{FitData, Sample};
use crate::simplex_qp::{objective, solve_vertex, Workspace};
use crate::FitError;
use nalgebra::Isometry3;
use rayon::prelude::*;
use rig::SparseWeights;

/// Vertices per parallel chunk (fixed, so results never depend on the thread count).
pub(crate) const VERTEX_CHUNK: usize = 64;
/// Vertices per parallel block of the right-hand-side product: about 128, the `I` vertices
/// split into equal blocks (which depends on `I` only, never on the thread count).
fn rhs_chunk(vertices: usize) -> usize {
    vertices.div_ceil(vertices.div_ceil(128).max(1)).max(1)
}
/// Examples per block of the right-hand-side product.
const EX_BLOCK: usize = 128;

/// Output of a weight solve.
#[derive(Clone, Debug, PartialEq)]
pub struct WeightSolution {
    /// The weights, `K` slots per vertex over `B` bones.
    pub weights: SparseWeights,
    /// `sum_k |v_ik - sum_j w_ij S_jk u_i|^2` per vertex, shape `(I,)` (Gram form, >= 0).
    pub vertex_errors: Vec<f64>,
    /// Root of the mean over examples and vertices of the squared error (Gram form).
    pub rmse: f64,
}

/// Refits all weights against fixed transforms of every bone. See the module doc.
///
/// The weight step of SSDR (Le & Deng 2012) for Mukai 2015's slide "Constrained Least Square
/// Problem": the normal equations are assembled here, each vertex is solved by
/// [`crate::simplex_qp`].
pub fn solve_weights<S: Sample>(
    data: &FitData<'_, S>,
    transforms: &[Isometry3<f64>],
    bones: usize,
    cfg: &WeightConfig,
    previous: Option<&SparseWeights>,
) -> Result<WeightSolution, FitError> {
    let t: Vec<T34> = transforms.iter().map(to34).collect();
    solve_weights34(data, &t, bones, cfg, previous)
}

/// [`solve_weights`] for transforms given as 3x4 affine matrices `[A | t]` (a scaling helper's
/// `[s R | t]`), shape `(K, B)`: the same checks, the same normal equations.
pub(crate) fn solve_weights34<S: Sample>(
    data: &FitData<'_, S>,
    transforms: &[T34],
    bones: usize,
    cfg: &WeightConfig,
    previous: Option<&SparseWeights>,
) -> Result<WeightSolution, FitError> {
    cfg.validate()?;
    let k = data.example_count();
    if k == 0 {
        return Err(FitError::TooFewExamples { what: "weight solve", needed: 1, found: 0 });
    }
    if bones == 0 {
        return Err(FitError::ZeroBones);
    }
    if transforms.len() != k * bones {
        return Err(FitError::Shape {
            what: "transforms (examples x bones)".into(),
            expected: k * bones,
            found: transforms.len(),
        });
    }
    if let Some(p) = previous {
        p.validate(data.vertex_count(), bones, 1e-6)
            .map_err(|e| FitError::Input { what: "previous weights", reason: e.to_string() })?;
    }
    let mut sys = WeightSystem::new(data.vertex_count(), bones);
    let cols: Vec<usize> = (0..bones).collect();
    sys.update_rhs(data, transforms, &cols, true);
    sys.update_moments(transforms, k);
    let ring = if cfg.smoothness > 0.0 { Some(data.bind.one_ring()) } else { None };
    Ok(sys.solve(data, cfg, previous, ring.as_deref()))
}

/// The per-vertex normal equations over `B` bones, kept between iterations so that columns of
/// bones whose transforms did not change (the locked primaries) are not recomputed.
#[derive(Clone, Debug)]
pub(crate) struct WeightSystem {
    pub vertices: usize,
    pub bones: usize,
    /// `M_ab = sum_k S_ak^T S_bk`, shape `(B, B)` of row-major 4x4.
    pub moments: Vec<[f64; 16]>,
    /// `N_ia = sum_k S_ak^T v_ik`, shape `(I, B)` of 4-vectors.
    pub rhs: Vec<[f64; 4]>,
    /// `c_i = sum_k |v_ik|^2`, shape `(I,)`.
    pub norms: Vec<f64>,
    /// Number of examples the sums run over.
    pub examples: usize,
    /// Whether bone `a` is a candidate of vertex `i`, shape `(I, B)`; inactive pairs have no
    /// right-hand side and are left out of the vertex's solve. All true unless restricted.
    pub active: Vec<bool>,
    /// The artist's skin kept fixed ([`FixedSkin`], `fit --keep-skin`): each vertex then
    /// solves only its helpers' weights ([`keep_vertex`]). `None`: every weight is free.
    pub fixed: Option<std::sync::Arc<FixedSkin>>,
}

impl WeightSystem {
    pub fn new(vertices: usize, bones: usize) -> Self {
        WeightSystem {
            vertices,
            bones,
            moments: vec![[0.0; 16]; bones * bones],
            rhs: vec![[0.0; 4]; vertices * bones],
            norms: vec![0.0; vertices],
            examples: 0,
            active: vec![true; vertices * bones],
            fixed: None,
        }
    }

    /// Grows to `bones` bones, keeping the existing columns (a helper was inserted).
    pub fn grow(&mut self, bones: usize) {
        if bones == self.bones {
            return;
        }
        let old = self.bones;
        let mut rhs = vec![[0.0; 4]; self.vertices * bones];
        for i in 0..self.vertices {
            rhs[i * bones..i * bones + old].copy_from_slice(&self.rhs[i * old..(i + 1) * old]);
        }
        let mut active = vec![true; self.vertices * bones];
        for i in 0..self.vertices {
            active[i * bones..i * bones + old]
                .copy_from_slice(&self.active[i * old..(i + 1) * old]);
        }
        self.rhs = rhs;
        self.active = active;
        self.bones = bones;
        self.moments = vec![[0.0; 16]; bones * bones];
    }

    /// Recomputes `N_ia` for the bones `cols` (and `c_i` if `norms`) from the transforms `t`
    /// `(K, B)`, streaming the examples once. See [`rhs_pass`].
    pub fn update_rhs<S: Sample>(
        &mut self,
        data: &FitData<'_, S>,
        t: &[T34],
        cols: &[usize],
        norms: bool,
    ) {
        self.examples = data.example_count();
        let chunks = rhs_pass(data, &self.active, self.bones, &[t], cols, norms);
        self.store(&chunks, 0, cols, norms);
    }

    /// [`Self::update_rhs`] of `self` from `t` and of `other` (same vertices, bones and
    /// `active`) from `t2`, in one pass over the examples (the extrapolated step's trial
    /// transforms share the pass of the accepted ones). `norms` are left as they are.
    pub fn update_rhs_pair<S: Sample>(
        &mut self,
        other: &mut WeightSystem,
        data: &FitData<'_, S>,
        t: &[T34],
        t2: &[T34],
        cols: &[usize],
    ) {
        debug_assert!(other.bones == self.bones && other.active == self.active);
        self.examples = data.example_count();
        other.examples = self.examples;
        let chunks = rhs_pass(data, &self.active, self.bones, &[t, t2], cols, false);
        self.store(&chunks, 0, cols, false);
        other.store(&chunks, 1, cols, false);
    }

    /// Writes table `l`'s columns `cols` of the pass result into `rhs` (zero where inactive).
    fn store(&mut self, chunks: &[RhsChunk], l: usize, cols: &[usize], norms: bool) {
        let b = self.bones;
        let nl = chunks.first().map(|c| c.tables).unwrap_or(1);
        let wide = 4 * cols.len() * nl;
        let size = rhs_chunk(self.vertices);
        for (ch, chunk) in chunks.iter().enumerate() {
            let i0 = ch * size;
            let n = size.min(self.vertices - i0);
            for i in i0..i0 + n {
                for &a in cols {
                    self.rhs[i * b + a] = [0.0; 4];
                }
            }
            for (ri, &li) in chunk.rows.iter().enumerate() {
                let i = i0 + li;
                for (c, &a) in cols.iter().enumerate() {
                    if self.active[i * b + a] {
                        let o = ri * wide + (c * nl + l) * 4;
                        self.rhs[i * b + a].copy_from_slice(&chunk.acc[o..o + 4]);
                    }
                }
            }
            if norms {
                self.norms[i0..i0 + n].copy_from_slice(&chunk.norms);
            }
        }
    }

    /// Recomputes every `M_ab` from `t` `(K, B)`; examples summed in fixed chunks, in order.
    pub fn update_moments(&mut self, t: &[T34], k_count: usize) {
        let b = self.bones;
        const EX_CHUNK: usize = 256;
        let chunks = k_count.div_ceil(EX_CHUNK);
        let partial: Vec<Vec<[f64; 16]>> = (0..chunks)
            .into_par_iter()
            .map(|c| {
                let mut m = vec![[0.0; 16]; b * b];
                for kk in c * EX_CHUNK..((c + 1) * EX_CHUNK).min(k_count) {
                    let tk = &t[kk * b..(kk + 1) * b];
                    for a in 0..b {
                        for bb in a..b {
                            let (sa, sb) = (&tk[a], &tk[bb]);
                            let out = &mut m[a * b + bb];
                            for p in 0..4 {
                                for q in 0..4 {
                                    out[p * 4 + q] += sa[p] * sb[q]
                                        + sa[4 + p] * sb[4 + q]
                                        + sa[8 + p] * sb[8 + q];
                                }
                            }
                        }
                    }
                }
                m
            })
            .collect();
        let mut m = vec![[0.0; 16]; b * b];
        for p in &partial {
            for (o, x) in m.iter_mut().zip(p) {
                for (a, y) in o.iter_mut().zip(x) {
                    *a += y;
                }
            }
        }
        for a in 0..b {
            for bb in 0..a {
                let src = m[bb * b + a];
                let dst = &mut m[a * b + bb];
                for p in 0..4 {
                    for q in 0..4 {
                        dst[p * 4 + q] = src[q * 4 + p];
                    }
                }
            }
        }
        self.moments = m;
    }

    /// Solves every vertex. `previous`: weights to never do worse than (and the smoothness
    /// prior); `ring`: 1-rings, needed when `cfg.smoothness > 0`.
    pub fn solve<S: Sample>(
        &self,
        data: &FitData<'_, S>,
        cfg: &WeightConfig,
        previous: Option<&SparseWeights>,
        ring: Option<&[Vec<u32>]>,
    ) -> WeightSolution {
        let kk = cfg.influences;
        let b = self.bones;
        let iv = self.vertices;
        let mut bones_out = vec![0u32; iv * kk];
        let mut w_out = vec![0.0f64; iv * kk];
        let mut err = vec![0.0f64; iv];
        let u = &data.bind.positions;
        bones_out
            .par_chunks_mut(VERTEX_CHUNK * kk)
            .zip(w_out.par_chunks_mut(VERTEX_CHUNK * kk))
            .zip(err.par_chunks_mut(VERTEX_CHUNK))
            .enumerate()
            .for_each(|(c, ((bo, wo), eo))| {
                let mut ws = Workspace::new(b);
                let mut keep = self.fixed.as_deref().map(|fx| KeepScratch::new(b, fx.primaries));
                for (li, e) in eo.iter_mut().enumerate() {
                    let i = c * VERTEX_CHUNK + li;
                    let ut = [u[i].x, u[i].y, u[i].z, 1.0];
                    // Gram and right-hand side.
                    for a in 0..b {
                        let n = &self.rhs[i * b + a];
                        ws.b[a] = ut[0] * n[0] + ut[1] * n[1] + ut[2] * n[2] + ut[3] * n[3];
                        for bb in a..b {
                            let m = &self.moments[a * b + bb];
                            let mut s = 0.0;
                            for p in 0..4 {
                                s += ut[p]
                                    * (m[p * 4] * ut[0]
                                        + m[p * 4 + 1] * ut[1]
                                        + m[p * 4 + 2] * ut[2]
                                        + m[p * 4 + 3] * ut[3]);
                            }
                            ws.g[a * b + bb] = s;
                            ws.g[bb * b + a] = s;
                        }
                    }
                    let slots = &mut bo[li * kk..(li + 1) * kk];
                    let wslots = &mut wo[li * kk..(li + 1) * kk];
                    if let (Some(fx), Some(ks)) = (self.fixed.as_deref(), keep.as_mut()) {
                        keep_vertex(
                            ks,
                            &ws.g,
                            &ws.b,
                            b,
                            fx,
                            i,
                            kk,
                            &self.active[i * b..(i + 1) * b],
                            cfg.smoothness,
                            previous,
                            ring,
                            slots,
                            wslots,
                        );
                    } else {
                        let prev: Option<&[u32]> =
                            previous.map(|p| &p.bones[i * p.influences..(i + 1) * p.influences]);
                        let prevw: Option<&[f64]> =
                            previous.map(|p| &p.weights[i * p.influences..(i + 1) * p.influences]);
                        // Smoothness prior.
                        if cfg.smoothness > 0.0 {
                            if let (Some(p), Some(r)) = (previous, ring) {
                                if !r[i].is_empty() {
                                    let tr: f64 =
                                        (0..b).map(|a| ws.g[a * b + a]).sum::<f64>() / b as f64;
                                    let s = cfg.smoothness * tr;
                                    let inv = 1.0 / r[i].len() as f64;
                                    ws.gs.copy_from_slice(&ws.g);
                                    ws.bs.copy_from_slice(&ws.b);
                                    for &nb in &r[i] {
                                        for (bone, w) in p.vertex(nb as usize) {
                                            if w > 0.0 {
                                                ws.bs[bone as usize] += s * w * inv;
                                            }
                                        }
                                    }
                                    for a in 0..b {
                                        ws.gs[a * b + a] += s;
                                    }
                                    ws.smooth = true;
                                }
                            }
                        }
                        solve_vertex(
                            &mut ws,
                            kk,
                            prev.zip(prevw),
                            &self.active[i * b..(i + 1) * b],
                        );
                        // Output: sorted by weight, largest first.
                        ws.order.clear();
                        ws.order.extend((0..b).filter(|&a| ws.best[a] > 0.0));
                        let best = &ws.best;
                        ws.order.sort_by(|&x, &y| {
                            best[y]
                                .partial_cmp(&best[x])
                                .unwrap_or(std::cmp::Ordering::Equal)
                                .then(x.cmp(&y))
                        });
                        // (`solve_vertex` keeps at most `kk` non-zeros; the sum runs over the
                        // slots kept all the same, so they sum to 1 whatever it returned.)
                        let sum: f64 = ws.order.iter().take(kk).map(|&a| best[a]).sum();
                        slots.fill(0);
                        wslots.fill(0.0);
                        for (s, &a) in ws.order.iter().enumerate().take(kk) {
                            slots[s] = a as u32;
                            wslots[s] = best[a] / sum;
                        }
                    }
                    // Error of the normalised weights (Gram form, unsmoothed).
                    ws.w.fill(0.0);
                    for s in 0..kk {
                        ws.w[slots[s] as usize] += wslots[s];
                    }
                    let f = objective(&ws.g, &ws.b, b, &ws.w);
                    *e = (f + self.norms[i]).max(0.0);
                }
            });
        let total: f64 = err.iter().sum();
        let rmse = (total / (iv as f64 * self.examples.max(1) as f64)).sqrt();
        WeightSolution {
            weights: SparseWeights { influences: kk, bones: bones_out, weights: w_out },
            vertex_errors: err,
            rmse,
        }
    }
}

/// The artist's skin kept fixed under the helpers (`fit --keep-skin`, [`crate::fit_helpers_keep_skin`]).
///
/// The rule: vertex `i` keeps its total weight 1 and its primaries keep the artist's ratios; a
/// helper's weight is taken out of the primaries' share in proportion,
/// `w_ij = (1 - s_i) a_ij` with `s_i = sum_h w_ih` (the helpers' weights, summed in increasing
/// bone order) and `a_ij` the artist's weights as given. A vertex no helper touches keeps
/// `a_ij` bit for bit (`s_i = 0`, the weights are copied); a vertex whose helpers take the
/// whole weight (the primaries' share `0` in the solve, `s_i = 1` up to rounding) keeps no
/// primary.
#[derive(Clone, Debug, PartialEq)]
pub struct FixedSkin {
    /// The artist's weights `a_ij` over the `J` primaries, shape `(I, K_a)`, each vertex
    /// summing to 1.
    pub weights: SparseWeights,
    /// `J`: the bones `0..J` are the primaries, `J..B` the helpers.
    pub primaries: usize,
}

impl FixedSkin {
    /// The artist's non-zero weights at vertex `i`.
    pub fn nonzeros(&self, i: usize) -> usize {
        self.weights.vertex(i).filter(|&(_, w)| w > 0.0).count()
    }
}

/// Per-thread scratch of [`keep_vertex`], sized for `B` bones of which `J` primaries.
pub(crate) struct KeepScratch {
    /// The reduced problem over `1 + H` unknowns: the artist's primaries as one bone (`0`),
    /// then the helpers (`1 + h`).
    wr: Workspace,
    active: Vec<bool>,
    prev_b: Vec<u32>,
    prev_w: Vec<f64>,
    /// The artist's non-zero `(bone, weight)` at the vertex, capacity `K_a`.
    art: Vec<(u32, f64)>,
    /// The vertex's output `(bone, weight)`, capacity `B`.
    out: Vec<(u32, f64)>,
}

impl KeepScratch {
    pub(crate) fn new(bones: usize, primaries: usize) -> Self {
        let m = 1 + bones.saturating_sub(primaries);
        KeepScratch {
            wr: Workspace::new(m),
            active: vec![false; m],
            prev_b: Vec::with_capacity(m),
            prev_w: Vec::with_capacity(m),
            art: Vec::with_capacity(bones),
            out: Vec::with_capacity(bones + 1),
        }
    }
}

/// One vertex's weights with the artist's skin `fx` kept ([`FixedSkin`]'s rule), written into
/// `slots`/`wslots` (`K` slots, largest weight first). `g` `(B, B)` and `b` `(B,)` are the
/// vertex's Gram system over every bone (see the module doc), `active` `(B,)` its candidate
/// bones.
///
/// Substituting `w_ij = (1 - s) a_ij` in Mukai 2015's objective (slide "Constrained Least
/// Square Problem") makes the artist's primaries one bone `A` with the transform blend
/// `sum_j a_ij S_jk`, weight `1 - s`: the helpers' weights are the simplex QP over `A` and the
/// candidate helpers, `G_AA = a^T G_pp a`, `G_Ah = a^T G_ph`, `b_A = a^T b_p`, solved exactly by
/// [`crate::simplex_qp`] (non-negative, `w_A + s = 1`, so `s <= 1`) with at most `1 + room`
/// non-zeros, `room = K - (the artist's non-zeros)`: a vertex whose artist weights already use
/// all `K` influences gets no helper. The previous support is re-solved as a fallback, so the
/// vertex's error never rises; the smoothness prior, if on, pulls `(1 - s, w_h)` towards the
/// 1-ring's previous values.
#[allow(clippy::too_many_arguments)]
pub(crate) fn keep_vertex(
    ks: &mut KeepScratch,
    g: &[f64],
    bv: &[f64],
    b: usize,
    fx: &FixedSkin,
    i: usize,
    kk: usize,
    active: &[bool],
    smoothness: f64,
    previous: Option<&SparseWeights>,
    ring: Option<&[Vec<u32>]>,
    slots: &mut [u32],
    wslots: &mut [f64],
) {
    let jn = fx.primaries;
    let hn = b - jn;
    let m = 1 + hn;
    ks.art.clear();
    ks.art.extend(fx.weights.vertex(i).filter(|&(_, w)| w > 0.0));
    let room = kk.saturating_sub(ks.art.len());
    ks.active[0] = true;
    let mut any = false;
    for h in 0..hn {
        let on = room > 0 && active[jn + h];
        ks.active[1 + h] = on;
        any |= on;
    }
    ks.out.clear();
    if !any {
        ks.out.extend_from_slice(&ks.art);
    } else {
        let wr = &mut ks.wr;
        wr.g.fill(0.0);
        wr.b.fill(0.0);
        let (mut gaa, mut ba) = (0.0, 0.0);
        for &(p, ap) in &ks.art {
            let p = p as usize;
            ba += ap * bv[p];
            for &(q, aq) in &ks.art {
                gaa += ap * aq * g[p * b + q as usize];
            }
        }
        wr.g[0] = gaa;
        wr.b[0] = ba;
        for h in (0..hn).filter(|&h| ks.active[1 + h]) {
            let a = jn + h;
            let mut s = 0.0;
            for &(p, ap) in &ks.art {
                s += ap * g[p as usize * b + a];
            }
            wr.g[1 + h] = s;
            wr.g[(1 + h) * m] = s;
            wr.b[1 + h] = bv[a];
            for h2 in (0..hn).filter(|&h2| ks.active[1 + h2]) {
                wr.g[(1 + h) * m + 1 + h2] = g[a * b + jn + h2];
            }
        }
        // Smoothness prior on the reduced weights (1 - s, w_h).
        if smoothness > 0.0 {
            if let (Some(p), Some(r)) = (previous, ring) {
                if !r[i].is_empty() {
                    let on = ks.active[..m].iter().filter(|&&x| x).count();
                    let tr: f64 =
                        (0..m).filter(|&x| ks.active[x]).map(|x| wr.g[x * m + x]).sum::<f64>();
                    let s = smoothness * tr / on as f64;
                    let inv = 1.0 / r[i].len() as f64;
                    wr.gs.copy_from_slice(&wr.g);
                    wr.bs.copy_from_slice(&wr.b);
                    for &nb in &r[i] {
                        let mut helpers = 0.0;
                        for (bone, w) in p.vertex(nb as usize) {
                            let bone = bone as usize;
                            if w > 0.0 && bone >= jn && bone < b {
                                helpers += w;
                                wr.bs[1 + bone - jn] += s * w * inv;
                            }
                        }
                        wr.bs[0] += s * (1.0 - helpers).max(0.0) * inv;
                    }
                    for x in 0..m {
                        wr.gs[x * m + x] += s;
                    }
                    wr.smooth = true;
                }
            }
        }
        // The previous support in reduced indices.
        ks.prev_b.clear();
        ks.prev_w.clear();
        if let Some(p) = previous {
            // `A` only if the previous primaries' share was non-zero: the support then stays
            // within `1 + room` non-zeros.
            for (bone, w) in p.vertex(i) {
                let bone = bone as usize;
                if w > 0.0 && bone >= jn && bone < b && ks.active[1 + bone - jn] {
                    ks.prev_b.push((1 + bone - jn) as u32);
                    ks.prev_w.push(w);
                }
            }
            if ks.prev_b.len() <= room
                && p.vertex(i).any(|(bone, w)| w > 0.0 && (bone as usize) < jn)
            {
                ks.prev_b.push(0);
                ks.prev_w.push(1.0);
            }
        }
        let prev = if previous.is_some() {
            Some((ks.prev_b.as_slice(), ks.prev_w.as_slice()))
        } else {
            None
        };
        solve_vertex(wr, 1 + room, prev, &ks.active[..m]);
        // s in increasing bone order; the primaries scaled by 1 - s.
        let mut s = 0.0;
        for h in 0..hn {
            if wr.best[1 + h] > 0.0 {
                s += wr.best[1 + h];
            }
        }
        // `A` out of the support (the helpers take the whole weight): no primary is kept,
        // even if rounding leaves `1 - s` a few ulps above 0.
        let scale = (1.0 - s).max(0.0);
        if wr.best[0] > 0.0 && scale > 0.0 {
            for &(p, ap) in &ks.art {
                let w = scale * ap;
                if w > 0.0 {
                    ks.out.push((p, w));
                }
            }
        }
        for h in 0..hn {
            if wr.best[1 + h] > 0.0 {
                ks.out.push(((jn + h) as u32, wr.best[1 + h]));
            }
        }
    }
    debug_assert!(ks.out.len() <= slots.len(), "vertex {i}: {} weights", ks.out.len());
    ks.out.sort_by(|x, y| {
        y.1.partial_cmp(&x.1).unwrap_or(std::cmp::Ordering::Equal).then(x.0.cmp(&y.0))
    });
    slots.fill(0);
    wslots.fill(0.0);
    for (s, &(bone, w)) in ks.out.iter().enumerate().take(slots.len()) {
        slots[s] = bone;
        wslots[s] = w;
    }
}

/// One vertex block's share of a [`rhs_pass`].
pub(crate) struct RhsChunk {
    /// Vertices of the block (offsets from its first) with an active column, shape `(R,)`.
    rows: Vec<usize>,
    /// Number of transform tables `L`.
    tables: usize,
    /// `N` of those rows, shape `(R, C, L, 4)`.
    acc: Vec<f64>,
    /// `c_i` of every vertex of the block when asked for, shape `(n,)`, else empty.
    norms: Vec<f64>,
}

/// The right-hand sides `N_ia = sum_k S_ak^T v_ik` of the bones `cols` for each transform table
/// in `tables` (each `(K, B)`), and `c_i = sum_k |v_ik|^2` if `norms`, for the active `(i, a)`
/// pairs (`active`: `(I, B)`).
///
/// As a matrix product `N = V Q` with `V` `(I, 3K)` the example positions and `Q` `(3K, 4 C L)`
/// the stacked transforms, the tables interleaved per bone: blocked over vertices ([`rhs_chunk`],
/// in parallel) and examples (`EX_BLOCK`, in order). A block's examples are gathered once into
/// `(nb, R, 3)` f64 ([`FitData::gather`], contiguous) and multiplied, per coordinate `r`, as the
/// strided `(R, nb)` matrix `V_r` by the rows `3k + r` of `Q`, each a single-threaded GEMM, so
/// the result does not depend on the thread count. A block multiplies only its rows (vertices)
/// with an active column, by only the runs of columns active on one of them: a helper
/// restricted to a small region costs in proportion to that region. With `norms` every row is
/// streamed.
fn rhs_pass<S: Sample>(
    data: &FitData<'_, S>,
    active: &[bool],
    b: usize,
    tables: &[&[T34]],
    cols: &[usize],
    norms: bool,
) -> Vec<RhsChunk> {
    let k_count = data.example_count();
    let iv = data.vertex_count();
    let nc = cols.len();
    let nl = tables.len();
    let wide = 4 * nc * nl;
    // Q: (3K, C, L, 4), row 3k + r, column (c L + l) 4 + p = S_{cols[c] k}[r][p] of table l.
    let mut q = vec![0.0f64; 3 * k_count * wide];
    if wide > 0 {
        q.par_chunks_mut(3 * wide).enumerate().for_each(|(k, rows)| {
            for (l, t) in tables.iter().enumerate() {
                for (c, &a) in cols.iter().enumerate() {
                    let m = &t[k * b + a];
                    for r in 0..3 {
                        for p in 0..4 {
                            rows[r * wide + (c * nl + l) * 4 + p] = m[r * 4 + p];
                        }
                    }
                }
            }
        });
    }
    let size = rhs_chunk(iv);
    (0..iv.div_ceil(size))
        .into_par_iter()
        .map(|ch| {
            let i0 = ch * size;
            let n = size.min(iv - i0);
            let act = |i: usize, c: usize| active[(i0 + i) * b + cols[c]];
            // Rows: the block's vertices with an active column (all with `norms`); runs:
            // maximal ranges `c0..c1` of columns active on some row.
            let rows: Vec<usize> =
                (0..n).filter(|&i| norms || (0..nc).any(|c| act(i, c))).collect();
            let mut runs: Vec<(usize, usize)> = Vec::new();
            for c in 0..nc {
                if rows.iter().any(|&i| act(i, c)) {
                    match runs.last_mut() {
                        Some(r) if r.1 == c => r.1 = c + 1,
                        _ => runs.push((c, c + 1)),
                    }
                }
            }
            let m = rows.len();
            let mut out = RhsChunk {
                rows,
                tables: nl,
                acc: vec![0.0; m * wide],
                norms: if norms { vec![0.0; n] } else { Vec::new() },
            };
            if m == 0 {
                return out;
            }
            let global: Vec<usize> = out.rows.iter().map(|&i| i0 + i).collect();
            let mut vb = vec![0.0f64; EX_BLOCK * m * 3];
            let mut k0 = 0;
            while k0 < k_count {
                let k1 = (k0 + EX_BLOCK).min(k_count);
                let nb = k1 - k0;
                let nrm = if norms { Some(out.norms.as_mut_slice()) } else { None };
                data.gather(&global, k0, k1, &mut vb[..nb * m * 3], nrm);
                for &(c0, c1) in &runs {
                    let col = 4 * nl * c0;
                    for r in 0..3 {
                        // SAFETY: live buffers with these shapes and strides: `V_r` is
                        // `vb[k' 3m + 3 ri + r]` (m x nb), `Q`'s rows 3 (k0 + k') + r, columns
                        // col .. col + 4 L (c1 - c0) (nb x ., row stride 3 wide), and the same
                        // columns of `acc` (m x ., row stride wide).
                        unsafe {
                            matrixmultiply::dgemm(
                                m,
                                nb,
                                4 * nl * (c1 - c0),
                                1.0,
                                vb.as_ptr().add(r),
                                3,
                                (3 * m) as isize,
                                q.as_ptr().add((3 * k0 + r) * wide + col),
                                (3 * wide) as isize,
                                1,
                                1.0,
                                out.acc.as_mut_ptr().add(col),
                                wide as isize,
                                1,
                            );
                        }
                    }
                }
                k0 = k1;
            }
            out
        })
        .collect()
}
