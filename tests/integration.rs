//! All integration tests in one binary (one link on a 2-core CI box), one
//! module per area.

mod util;

mod bambu;
mod bgcode;
mod budget;
mod core;
mod cura;
mod curve;
mod flats;
mod gcode;
mod print_time;
mod threemf;
