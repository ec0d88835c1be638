//! The synthetic world as a simulator: seeded room worlds ([`world`]), a ray caster that renders
//! any pose ([`render`]), robots that drive them the way the dataset robots did ([`drive`]), a
//! robot under velocity commands that collides with walls ([`robot`]), routes with arc length
//! ([`route`]) and the paper's deployment experiments as seeded scenarios ([`scenario`]).
//!
//! A shared leaf: `data` writes datasets from it and `eval` closes the navigation loop over it;
//! it knows worlds and poses, never models, maps on disk or the navigator.

pub mod drive;
pub mod render;
pub mod robot;
pub mod route;
pub mod scenario;
pub mod world;

pub use drive::{drive_recovery, drive_route, mean_step, DriveParams, Planner};
pub use render::{render, Camera, Pose, DEFAULT_HFOV_DEG};
pub use robot::{Collision, Noise, Robot, RobotParams};
pub use route::Route;
pub use scenario::{Door, Scenario, ScenarioConfig, ScenarioKind};
pub use world::{World, WorldParams};
