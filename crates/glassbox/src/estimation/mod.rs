//! State estimation: what the controller sees of a car whose sensors are noisy.
//!
//! * [`ekf`]: an extended Kalman filter whose process model is the controller's own (the OCP's
//!   stage, physics or the blend), its Jacobian from the same tape the solver differentiates.

pub mod ekf;

pub use ekf::{nees, Ekf, EkfSettings, EkfStatus};
