//! The physical model of the experiment: chamber geometry, initial velocity, photodetachment
//! time and quantum reflection. Pure functions of the configuration, no I/O.

pub mod geometry;
pub mod photodetachment;
pub mod reflection;
pub mod velocity;
