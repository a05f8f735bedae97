//! The safety maths shared by the onboard guard and the offboard planner: dynamics, barrier
//! functions, nominal controllers and the CBF-QP safety filter. Pure and synchronous.
#![warn(missing_docs)]

pub mod barrier;
pub mod clf;
pub mod dynamics;
pub mod filter;

pub use barrier::{CircleBarrier, InputConstraint};
pub use clf::ClfNominal;
pub use dynamics::{ControlAffine, SingleIntegrator, Unicycle};
pub use filter::{FilterOutcome, FilterResult, FilterSettings, InputBox, SafetyFilter};
pub use nalgebra::{Point2, Vector2};
