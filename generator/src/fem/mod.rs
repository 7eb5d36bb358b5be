//! Co-rotational FEM: element kernels, the mesh model (set-up once per mesh), the per-pose
//! quasi-static solve and the implicit-Euler dynamic step.
pub mod dynamic;
pub mod element;
pub mod model;
pub mod solve;
