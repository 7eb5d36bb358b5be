//! Example generation: sampling, TetGen, co-rotational FEM with muscles.
