//! Adapters between the core and files. The core never reads or writes files itself.

pub mod csv;
pub mod mcap;
