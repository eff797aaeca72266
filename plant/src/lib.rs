//! The PHANToM Premium 1.5A plant of armc: a 3-DOF nonlinear rigid-body model
//! M(q) q'' + C(q, q') q' + N(q) = tau after Cavusoglu, Feygin and Tendick (2002), its
//! motors, friction, hard stops and encoders, and a fixed-step integrator. No FMI in
//! here: the FMU's adapter lives with its cdylib in `plant/fmu/`. The controller's nominal model reuses [`dynamics`] and [`kinematics`] with
//! its own [`params::Inertial`], so both sides run one set of equations.

pub mod control;
pub mod dynamics;
pub mod integrate;
pub mod kinematics;
pub mod params;

pub use integrate::{JointState, Phantom};
pub use params::PhantomParams;
