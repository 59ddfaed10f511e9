//! All integration tests in one binary (one link on a 2-core CI box), one
//! module per area.

mod util;

mod budget;
mod bgcode;
mod core;
mod cura;
mod curve;
mod gcode;
mod threemf;
