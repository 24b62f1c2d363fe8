//! State estimation: what the controller sees of a car whose sensors are noisy.
//!
//! * [`ekf`]: an extended Kalman filter whose process model is the controller's own (the OCP's
//!   stage, physics or the blend), its Jacobian from the same tape the solver differentiates;
//! * [`joint`]: the state and the blend's weights in one filter, in place of the Governor on
//!   noisy sensors.

pub mod ekf;
pub mod joint;

pub use ekf::{nees, Ekf, EkfSettings, EkfStatus};
pub use joint::{JointEkf, JointSettings};
