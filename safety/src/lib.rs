//! The safety maths shared by the onboard guard and the offboard planner: dynamics, barrier
//! functions, nominal controllers and the CBF-QP safety filter. Pure and synchronous.
#![warn(missing_docs)]

pub mod back_out;
pub mod barrier;
pub mod clf;
pub mod contact;
pub mod dynamics;
pub mod exact;
pub mod filter;
pub mod margin;
pub mod pid;
pub mod sweep;

pub use barrier::{CircleBarrier, FrontalPriority, InputConstraint, LookAhead, PolygonBarrier};
pub use clf::ClfNominal;
pub use dynamics::{
    odom_velocity_to_base_within, ControlAffine, KinematicBicycle, SingleIntegrator, Unicycle,
};
pub use filter::{FilterOutcome, FilterResult, FilterSettings, InputBox, QpBackend, SafetyFilter};
pub use nalgebra::{Point2, Vector2};
pub use pid::{HeadingDistancePid, Pid, PositionPid};
pub use sweep::SweptPath;
