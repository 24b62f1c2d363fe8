//! Parameter sets of the single-track model.

use serde::{Deserialize, Serialize};

/// Which lateral tyre law the model uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TireModel {
    /// `F = D sin(C atan(B alpha))`.
    Simplified,
    /// `F = Sv + D sin(C atan(B a - E (B a - atan(B a))))`, `a = alpha + Sh`.
    Full,
}

/// Pacejka coefficients of one axle. `e`, `sh`, `sv` are used by [`TireModel::Full`] only.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tire {
    /// Stiffness factor `B`.
    pub b: f64,
    /// Shape factor `C`.
    pub c: f64,
    /// Peak factor `D`, N.
    pub d: f64,
    /// Curvature factor `E`.
    pub e: f64,
    /// Horizontal shift `Sh`, rad.
    pub sh: f64,
    /// Vertical shift `Sv`, N.
    pub sv: f64,
}

impl Tire {
    const fn simple(b: f64, c: f64, d: f64) -> Self {
        Tire { b, c, d, e: 0.0, sh: 0.0, sv: 0.0 }
    }
}

/// Box and rate limits of the inputs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputLimits {
    /// Duty cycle bounds `[min, max]`.
    pub duty: [f64; 2],
    /// Steering angle bound (symmetric), rad.
    pub steer: f64,
    /// Steering rate bound, rad/s (`|d delta| <= rate * Ts` per sample).
    pub steer_rate: f64,
}

/// The constants of one car (SI units).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CarParams {
    /// The set's name (`orca`, `orca-dd`, `f1tenth`).
    pub name: String,
    /// Mass, kg.
    pub m: f64,
    /// Yaw inertia, kg m^2.
    pub iz: f64,
    /// Distance from the centre of gravity to the front axle, m.
    pub lf: f64,
    /// Distance from the centre of gravity to the rear axle, m.
    pub lr: f64,
    /// Simplified or full Pacejka.
    pub tire_model: TireModel,
    /// Front tyre.
    pub front: Tire,
    /// Rear tyre.
    pub rear: Tire,
    /// Drivetrain gain `Cm1`, N.
    pub cm1: f64,
    /// Drivetrain speed loss `Cm2`, kg/s.
    pub cm2: f64,
    /// Rolling resistance `Cr0`, N.
    pub cr0: f64,
    /// Drag `Cr2`, kg/m.
    pub cr2: f64,
    /// Input limits.
    pub limits: InputLimits,
    /// The car's size relative to the 1:43 tracks and operating box ([`CarParams::track_scale`]).
    #[serde(default = "one")]
    pub scale: f64,
    /// The reference speed the experiments track by default, m/s.
    #[serde(default = "one")]
    pub v_ref: f64,
}

fn one() -> f64 {
    1.0
}

/// The names accepted by [`CarParams::by_name`].
pub const CAR_NAMES: [&str; 3] = ["orca", "orca-dd", "f1tenth"];

impl CarParams {
    /// The 1:43 ORCA car (Liniger et al., MPCC; BayesRace), simplified Pacejka.
    pub fn orca() -> Self {
        CarParams {
            name: "orca".into(),
            m: 0.041,
            iz: 27.8e-6,
            lf: 0.029,
            lr: 0.033,
            tire_model: TireModel::Simplified,
            front: Tire::simple(2.579, 1.2, 0.192),
            rear: Tire::simple(3.3852, 1.2691, 0.1737),
            cm1: 0.287,
            cm2: 0.0545,
            cr0: 0.0518,
            cr2: 0.00035,
            limits: InputLimits { duty: [-0.1, 1.0], steer: 0.35, steer_rate: 5.0 },
            scale: 1.0,
            v_ref: 1.0,
        }
    }

    /// The ORCA car with the full Pacejka tyres identified by Deep Dynamics.
    pub fn orca_dd() -> Self {
        CarParams {
            name: "orca-dd".into(),
            tire_model: TireModel::Full,
            front: Tire { b: 5.579, c: 1.2, d: 0.192, e: -0.083, sh: -0.0013, sv: 0.00043 },
            rear: Tire { b: 5.3852, c: 1.2691, d: 0.1737, e: -0.019, sh: -0.00376, sv: 0.00091 },
            ..Self::orca()
        }
    }

    /// A 1:10 F1TENTH car. Derived here, not published: no source gives Pacejka or duty-cycle
    /// coefficients for it. Geometry and inertia are f1tenth_gym's (`m = 3.74`, `Iz = 0.04712`,
    /// `lf = 0.15875`, `lr = 0.17145`, `mu = 1.0489`, `Csf = 4.718`, `Csr = 5.4562`). Then
    ///
    /// * static axle loads `Fz_f = m g lr / (lf + lr) = 19.05 N`, `Fz_r = m g lf / (lf + lr) = 17.64 N`;
    /// * peak forces `D = mu Fz`: `Df = 19.98 N`, `Dr = 18.50 N`;
    /// * shape factor `C = 1.2`; stiffness factor from the cornering stiffness `mu Cs Fz = B C D`:
    ///   `Bf = mu Csf Fz_f / (C Df) = 3.93`, `Br = mu Csr Fz_r / (C Dr) = 4.55`;
    /// * `Cm1 = m * 9.51 m/s^2 = 35.6 N` (peak acceleration at full duty);
    /// * rolling resistance `Cr0 = 0.48 N`, aerodynamic drag `Cr2 = rho Cd A / 2 = 0.0138 kg/m`;
    /// * `Cm2 = 1.48 kg/s` so that the top speed at `D = 1` is about 20 m/s:
    ///   `Cm1 - 20 Cm2 - Cr0 - 400 Cr2 = 0`.
    pub fn f1tenth() -> Self {
        CarParams {
            name: "f1tenth".into(),
            m: 3.74,
            iz: 0.04712,
            lf: 0.15875,
            lr: 0.17145,
            tire_model: TireModel::Simplified,
            front: Tire::simple(3.93, 1.2, 19.98),
            rear: Tire::simple(4.55, 1.2, 18.50),
            cm1: 35.6,
            cm2: 1.48,
            cr0: 0.48,
            cr2: 0.0138,
            limits: InputLimits { duty: [-1.0, 1.0], steer: 0.4189, steer_rate: 3.2 },
            // the 1:10 car on the 1:43 tracks scaled by 4.3; 2.5 m/s, the speed its library's
            // box covers as 1 m/s covers the 1:43 car's
            scale: 4.3,
            v_ref: 2.5,
        }
    }

    /// The car's size relative to the 1:43 tracks and operating box: 1 for the 1:43 cars, 4.3
    /// for f1tenth (1:10), whose runs use the ETHZ track scaled by 4.3 and whose specialists are
    /// trained on the 1:43 box with its speeds scaled by 4.3.
    pub fn track_scale(&self) -> f64 {
        self.scale
    }

    /// Looks a parameter set up by name; the error lists the valid names.
    /// Top speed on the straight at full duty (`D = 1`) and the nominal regime, m/s: where the
    /// drive force `(Cm1 - Cm2 v)` meets the resistance `Cr0 + Cr2 v^2`.
    pub fn top_speed(&self) -> f64 {
        let (a, b, c) = (self.cr2, self.cm2, self.cr0 - self.cm1 * self.limits.duty[1]);
        if a <= 0.0 {
            return -c / b;
        }
        (-b + (b * b - 4.0 * a * c).sqrt()) / (2.0 * a)
    }

    /// The parameter set called `name` (valid: [`CAR_NAMES`]).
    pub fn by_name(name: &str) -> Result<Self, crate::Error> {
        match name {
            "orca" => Ok(Self::orca()),
            "orca-dd" => Ok(Self::orca_dd()),
            "f1tenth" => Ok(Self::f1tenth()),
            other => Err(crate::Error::unknown("car", other, CAR_NAMES.join(", "))),
        }
    }
}
