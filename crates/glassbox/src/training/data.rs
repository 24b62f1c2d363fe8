//! Training data of a specialist: per regime, uniform samples over the operating box plus
//! "chirp" trajectories of the ground truth (frequency-swept steering and throttle) that reach
//! high-slip states; labels are the exact accelerations. Deterministic from a seed.

use crate::util::rng::Rng;
use crate::vehicle::{self, CarParams, Integrator, Regime, NU, NV, NX, NZ};

pub use crate::specialist::provenance::DataSettings;
pub use crate::specialist::OperatingBox;

/// Inputs `z` and exact labels `(vx', vy', omega')`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Dataset {
    /// Inputs `z`.
    pub z: Vec<[f64; NZ]>,
    /// Labels `(vx', vy', omega')`.
    pub y: Vec<[f64; NV]>,
}

impl Dataset {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.z.len()
    }

    /// Whether there is no sample.
    pub fn is_empty(&self) -> bool {
        self.z.is_empty()
    }

    /// CSV with header `vx,vy,omega,D,delta,dvx,dvy,domega` (full precision).
    pub fn to_csv(&self) -> String {
        let mut s = String::from("vx,vy,omega,D,delta,dvx,dvy,domega\n");
        for (z, y) in self.z.iter().zip(&self.y) {
            let row: Vec<String> = z.iter().chain(y).map(|v| format!("{v:e}")).collect();
            s.push_str(&row.join(","));
            s.push('\n');
        }
        s
    }
}

/// Training and validation sets of one regime.
#[derive(Clone, Debug, PartialEq)]
pub struct Split {
    /// The training set.
    pub train: Dataset,
    /// The validation set.
    pub validation: Dataset,
    /// How many samples came from chirp trajectories (before the split).
    pub chirp_samples: usize,
}

/// The hybrid data set of `regime`: uniform samples, then chirp trajectories simulated with the
/// ground truth (RK4, 4 sub-steps) from random states in the box, kept while they stay within the
/// box widened by [`DataSettings::chirp_margin`] (half its size by default); shuffled, then split.
///
/// Sizes that leave the training or the validation set empty (too few samples for
/// `validation_fraction`) are an error naming the sizes, not an empty file later.
pub fn generate(
    car: &CarParams,
    regime: &Regime,
    bx: &OperatingBox,
    s: &DataSettings,
) -> crate::Result<Split> {
    let mut rng = Rng::new(s.seed);
    let mut all = Dataset::default();
    for _ in 0..s.uniform {
        let z = bx.sample(&mut rng);
        all.y.push(vehicle::accelerations(car, regime, &z));
        all.z.push(z);
    }
    let ts = 0.02;
    let steps = (s.chirp_seconds / ts).round() as usize;
    let integrator = Integrator::Rk4 { substeps: 4 };
    let mut chirp_samples = 0;
    for _ in 0..s.chirps {
        let z0 = bx.sample(&mut rng);
        let mut x: [f64; NX] = [0.0, 0.0, 0.0, z0[0], 0.5 * z0[1], 0.5 * z0[2]];
        // steering and throttle sweep [f0, f1] with random phases and amplitudes
        let amp_s = rng.range(0.3, 1.0) * bx.steer[1];
        let (mid_d, amp_d) =
            (0.5 * (bx.duty[0] + bx.duty[1]), rng.range(0.2, 0.5) * (bx.duty[1] - bx.duty[0]));
        let tau = std::f64::consts::TAU;
        let (ph_s, ph_d) = (rng.range(0.0, tau), rng.range(0.0, tau));
        let (f0, f1) = (s.chirp_hz[0], s.chirp_hz[1]);
        let t_end = steps as f64 * ts;
        for k in 0..steps {
            let t = k as f64 * ts;
            let phase = 2.0 * std::f64::consts::PI * (f0 * t + 0.5 * (f1 - f0) * t * t / t_end);
            let u: [f64; NU] = [
                (mid_d + amp_d * (phase + ph_d).sin()).clamp(bx.duty[0], bx.duty[1]),
                (amp_s * (phase + ph_s).sin()).clamp(bx.steer[0], bx.steer[1]),
            ];
            let z = vehicle::dynamic_input(&x, &u);
            if !bx.contains(&z, s.chirp_margin) {
                break;
            }
            all.y.push(vehicle::accelerations(car, regime, &z));
            all.z.push(z);
            chirp_samples += 1;
            x = integrator.step(|x: &[f64; NX]| vehicle::derivative(car, regime, x, &u), &x, ts);
        }
    }
    // Fisher-Yates shuffle, then the split
    for i in (1..all.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        all.z.swap(i, j);
        all.y.swap(i, j);
    }
    let n_val = ((all.len() as f64) * s.validation_fraction).round() as usize;
    let n_train = all.len() - n_val;
    if n_val == 0 || n_train == 0 {
        return Err(crate::Error::setting(
            "data.uniform, data.chirps",
            format!("{}, {}", s.uniform, s.chirps),
            format!(
                "sizes that leave both sets non-empty: {} samples ({} of them from chirps) split at \
                 validation_fraction {} give {n_train} for training and {n_val} for validation",
                all.len(),
                chirp_samples,
                s.validation_fraction
            ),
        ));
    }
    let validation = Dataset { z: all.z.split_off(n_train), y: all.y.split_off(n_train) };
    Ok(Split { train: all, validation, chirp_samples })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_is_deterministic_labelled_exactly_and_split() {
        let car = CarParams::orca();
        let bx = OperatingBox::for_car(&car);
        let s = DataSettings::quick();
        let a = generate(&car, &Regime::WET, &bx, &s).unwrap();
        let b = generate(&car, &Regime::WET, &bx, &s).unwrap();
        assert_eq!(a, b, "same seed, same data");
        let c = generate(&car, &Regime::WET, &bx, &DataSettings { seed: 2, ..s.clone() }).unwrap();
        assert_ne!(a.train.z, c.train.z);
        let total = a.train.len() + a.validation.len();
        assert_eq!(total, s.uniform + a.chirp_samples);
        assert!(a.chirp_samples > 100, "chirps contributed {}", a.chirp_samples);
        assert_eq!(a.validation.len(), (total as f64 * 0.2).round() as usize);
        for (z, y) in a.train.z.iter().zip(&a.train.y).take(50) {
            assert_eq!(*y, vehicle::accelerations(&car, &Regime::WET, z));
        }
        // chirps reach beyond the uniform box's slip: larger |vy| than most uniform samples
        let max_vy = a.train.z.iter().chain(&a.validation.z).map(|z| z[1].abs()).fold(0.0, f64::max);
        assert!(max_vy > 0.3, "max |vy| {max_vy}");
        assert!(a.train.z.iter().any(|z| !bx.contains(z, 0.0)), "chirps leave the box by default");
        // with no margin every sample is inside the box
        let d = generate(&car, &Regime::WET, &bx, &DataSettings { chirp_margin: 0.0, ..s.clone() }).unwrap();
        assert!(d.train.z.iter().chain(&d.validation.z).all(|z| bx.contains(z, 0.0)));
        assert!(d.chirp_samples > 0 && d.chirp_samples < a.chirp_samples);
    }

    #[test]
    fn bad_settings_are_rejected() {
        assert!(DataSettings { validation_fraction: 1.0, ..DataSettings::quick() }.validate().is_err());
        // valid settings whose sizes leave a set empty: refused when generated, naming the sizes
        let car = CarParams::orca();
        let bx = OperatingBox::for_car(&car);
        let few = DataSettings { uniform: 2, chirps: 0, ..DataSettings::quick() };
        few.validate().unwrap();
        let err = generate(&car, &Regime::NOMINAL, &bx, &few).unwrap_err().to_string();
        assert!(err.contains("2 for training and 0 for validation"), "{err}");
        let three = DataSettings { uniform: 3, ..few };
        let s = generate(&car, &Regime::NOMINAL, &bx, &three).unwrap();
        assert_eq!((s.train.len(), s.validation.len()), (2, 1));
        assert!(DataSettings { uniform: 0, chirps: 0, ..DataSettings::quick() }.validate().is_err());
        assert!(DataSettings { chirp_margin: -0.1, ..DataSettings::quick() }.validate().is_err());
        assert!(DataSettings { chirp_margin: f64::NAN, ..DataSettings::quick() }.validate().is_err());
        let car = CarParams::orca();
        let bx = OperatingBox::racing(&car);
        for (name, bad) in [
            ("operating_box.vx", OperatingBox { vx: [3.0, 1.0], ..bx }),
            ("operating_box.vy", OperatingBox { vy: [f64::NAN, 0.5], ..bx }),
            ("operating_box.steer", OperatingBox { steer: [0.0, f64::INFINITY], ..bx }),
        ] {
            let e =
                DataSettings { operating_box: Some(bad), ..DataSettings::quick() }.validate().unwrap_err();
            assert!(e.to_string().contains(name), "`{e}` should name {name}");
        }
        assert!(OperatingBox::by_name("wide", &car).unwrap_err().to_string().contains("racing"));
    }

    /// A manifest written before the box was recorded reads as the car's tracking box, and a
    /// recorded box reads back as written.
    #[test]
    fn the_operating_box_is_recorded_only_when_it_is_not_the_tracking_one() {
        let car = CarParams::orca();
        let old = DataSettings::default();
        let text = serde_json::to_string(&old).unwrap();
        assert!(!text.contains("operating_box"), "{text}");
        let back: DataSettings = serde_json::from_str(&text).unwrap();
        assert_eq!(back.operating_box(&car), OperatingBox::for_car(&car));
        let race = DataSettings { operating_box: Some(OperatingBox::racing(&car)), ..old };
        let back: DataSettings = serde_json::from_str(&serde_json::to_string(&race).unwrap()).unwrap();
        assert_eq!(back, race);
        // f1tenth's racing box scales with its track
        let f1 = CarParams::by_name("f1tenth").unwrap();
        assert!((OperatingBox::racing(&f1).vx[1] - 3.8 * f1.track_scale()).abs() < 1e-12);
    }
}
