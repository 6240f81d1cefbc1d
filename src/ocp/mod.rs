//! The gradient-based baseline: a nonlinear MPC on the shared model, solved by real-time
//! iteration (one structured QP per control step), for the tracking and contouring objectives.

pub mod qp;
