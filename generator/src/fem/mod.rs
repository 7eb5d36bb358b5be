//! Quasi-static co-rotational FEM: element kernels, the mesh model (set-up once per mesh) and
//! the per-pose solve.
pub mod element;
pub mod model;
pub mod solve;
