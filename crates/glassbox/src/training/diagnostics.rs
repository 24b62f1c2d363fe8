//! Where a specialist's error lies: its RMSE on a data set per output and per region of the
//! state space (inside or outside the operating box the uniform samples cover, low or high body
//! slip angle `atan2(vy, vx)`), with each region's share of the squared error.
//!
//! Errors are in normalised output units, `(Psi(z) - y) / std_y` with the output statistics of
//! the specialist, the units of [`TrainReport::val_rmse_normalized`](super::train::TrainReport).

use super::data::Dataset;
use crate::specialist::mlp::Mlp;
use crate::specialist::OperatingBox;
use crate::vehicle::NV;
use serde::Serialize;

/// The error of one region.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RegionError {
    /// Inside the operating box (the range of the uniform samples; chirps leave it).
    pub inside_box: bool,
    /// `|atan2(vy, vx)|` above the slip threshold.
    pub high_slip: bool,
    /// Samples in the region.
    pub samples: usize,
    /// RMSE over the region's samples and the three outputs (0 for an empty region).
    pub rmse_normalized: f64,
    /// The region's part of the total squared error (the regions' shares sum to 1).
    pub share_of_squared_error: f64,
}

/// A specialist's error on a data set.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ErrorBreakdown {
    /// Validation samples.
    pub samples: usize,
    /// RMSE over all samples and outputs.
    pub rmse_normalized: f64,
    /// RMSE per output `(vx', vy', omega')`.
    pub rmse_per_output: [f64; NV],
    /// The slip angle (rad) that separates low from high slip.
    pub slip_threshold: f64,
    /// Four regions: (inside, low slip), (inside, high slip), (outside, low), (outside, high).
    pub regions: Vec<RegionError>,
}

/// The error of `mlp` on `data`, by region of `bx` and of the slip angle `slip_threshold`.
pub fn breakdown(mlp: &Mlp, data: &Dataset, bx: &OperatingBox, slip_threshold: f64) -> ErrorBreakdown {
    let std = &mlp.output.std;
    let mut per_output = [0.0; NV];
    // (samples, sum of squared errors) per region, indexed 2 * outside + high
    let mut regions = [(0usize, 0.0f64); 4];
    for (z, y) in data.z.iter().zip(&data.y) {
        let p = mlp.forward(z);
        let mut se = 0.0;
        for d in 0..NV {
            let e = (p[d] - y[d]) / std[d];
            per_output[d] += e * e;
            se += e * e;
        }
        let outside = !bx.contains(z, 0.0);
        let high = z[1].atan2(z[0]).abs() > slip_threshold;
        let r = &mut regions[2 * outside as usize + high as usize];
        r.0 += 1;
        r.1 += se;
    }
    let n = data.len();
    let total: f64 = per_output.iter().sum();
    let rmse = |se: f64, count: usize| if count == 0 { 0.0 } else { (se / (count * NV) as f64).sqrt() };
    ErrorBreakdown {
        samples: n,
        rmse_normalized: rmse(total, n),
        rmse_per_output: per_output.map(|se| if n == 0 { 0.0 } else { (se / n as f64).sqrt() }),
        slip_threshold,
        regions: regions
            .iter()
            .enumerate()
            .map(|(k, &(count, se))| RegionError {
                inside_box: k < 2,
                high_slip: k % 2 == 1,
                samples: count,
                rmse_normalized: rmse(se, count),
                share_of_squared_error: if total > 0.0 { se / total } else { 0.0 },
            })
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::training::data::{generate, DataSettings};
    use crate::training::train::{train, TrainSettings};
    use crate::vehicle::{CarParams, Regime};

    /// The breakdown's total is the training report's validation RMSE, its regions partition the
    /// samples and the squared error, and each region's RMSE is its own samples' RMSE.
    #[test]
    fn breakdown_partitions_the_validation_error() {
        let car = CarParams::orca();
        let bx = OperatingBox::for_car(&car);
        let split = generate(&car, &Regime::NOMINAL, &bx, &DataSettings::quick()).unwrap();
        let s = TrainSettings { lbfgs_iterations: 20, ..TrainSettings::quick() };
        let (mlp, report) = train(&split.train, &split.validation, &s, |_| {}).unwrap();
        let b = breakdown(&mlp, &split.validation, &bx, 0.2);
        assert_eq!(b.samples, split.validation.len());
        let rel = (b.rmse_normalized - report.val_rmse_normalized).abs() / report.val_rmse_normalized;
        assert!(rel < 1e-9, "{} vs the report's {}", b.rmse_normalized, report.val_rmse_normalized);
        assert_eq!(b.regions.iter().map(|r| r.samples).sum::<usize>(), b.samples);
        let shares: f64 = b.regions.iter().map(|r| r.share_of_squared_error).sum();
        assert!((shares - 1.0).abs() < 1e-12, "shares sum to {shares}");
        // the chirps leave the box, so both inside and outside hold samples
        assert!(b.regions.iter().any(|r| r.inside_box && r.samples > 0));
        assert!(b.regions.iter().any(|r| !r.inside_box && r.samples > 0));
        // one region by hand: outside the box
        let (mut count, mut se) = (0, 0.0);
        for (z, y) in split.validation.z.iter().zip(&split.validation.y) {
            if !bx.contains(z, 0.0) && z[1].atan2(z[0]).abs() <= 0.2 {
                let p = mlp.forward(z);
                count += 1;
                se += (0..NV).map(|d| ((p[d] - y[d]) / mlp.output.std[d]).powi(2)).sum::<f64>();
            }
        }
        let r = &b.regions[2];
        assert!(!r.inside_box && !r.high_slip);
        assert_eq!(r.samples, count);
        if count > 0 {
            assert!((r.rmse_normalized - (se / (3 * count) as f64).sqrt()).abs() < 1e-15);
        }
    }
}
