pub mod checkpoint;
pub mod loss;
pub mod optim;
pub mod schedule;
