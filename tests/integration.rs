//! All integration tests in one binary (one link on a 2-core CI box), one
//! module per area.

mod util;

mod bambu;
mod batch;
mod bgcode;
mod budget;
mod core;
mod cura;
mod curve;
mod docs;
mod editor;
mod flats;
mod gcode;
mod octoprint;
mod print_time;
mod threemf;
mod webdriver;
