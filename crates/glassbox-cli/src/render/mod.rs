//! Figures and tables: plotters SVG figures of runs and tracks, the study's HTML report, and one
//! table model rendered as Markdown and HTML.

pub mod report;
pub mod table;
