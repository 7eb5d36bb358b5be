//! Fitting: extended SSDR with helper bones, LASSO controllers, evaluation.
