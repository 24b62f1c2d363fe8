//! Figures and tables: plotters SVG figures of runs and the study's HTML report.

pub mod report;
