//! The plant's conditions after the shift: a regime `(mu, mass, drag)` reached by a step, a ramp
//! or on a patch of the track, and the tyre's shape, as a user writes them.
//!
//! * `mu=0.35,mass=1.3`: a step at the shift time to that regime (fields not given stay
//!   nominal);
//! * `ramp:mu=1->0.4:5`: from the regime before (nominal) to `mu = 0.4`, linearly over 5 s from
//!   the shift (the `from->` part may be left out; given, it must be the regime before);
//! * `patch:mu=0.5:s=6..11`: from the shift on, `mu = 0.5` between arc lengths 6 and 11 m of the
//!   track, every lap, nominal elsewhere;
//! * `b=1.2` or `c=0.8` beside the regime's fields (any form): the Pacejka stiffness `B` or shape
//!   `C` of both axles scaled (a tyre no specialist was trained on; the physics controllers keep
//!   the nominal tyre).
//!
//! Rain builds up (a ramp), a wet corner is a patch, a payload is a mass step, worn tyres change
//! the shape: the conditions beyond and between the library's regimes (docs/beyond-the-library.md).

use crate::vehicle::{CarParams, Regime};
use serde::Serialize;

/// How the regime changes at the shift.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Change {
    /// At the shift time, at once.
    #[default]
    Step,
    /// Linearly from the regime before, over `over_s` seconds from the shift.
    Ramp {
        /// Length of the ramp, s (> 0).
        over_s: f64,
    },
    /// From the shift on, on the arc lengths `[from_m, to_m)` of the track (every lap); the regime
    /// before elsewhere.
    Patch {
        /// Start of the patch, m of arc length.
        from_m: f64,
        /// End of the patch, m of arc length (> `from_m`).
        to_m: f64,
    },
}

impl Change {
    /// Whether it is the plain step (what the named scenarios do).
    pub fn is_step(&self) -> bool {
        *self == Change::Step
    }
}

/// Scales of the tyres' Pacejka stiffness `B` and shape `C` (both axles); `(1, 1)` is the car's
/// own tyre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TyreShape {
    /// Scale of `B`.
    pub b: f64,
    /// Scale of `C`.
    pub c: f64,
}

impl Default for TyreShape {
    fn default() -> Self {
        TyreShape { b: 1.0, c: 1.0 }
    }
}

impl TyreShape {
    /// Whether it is the car's own tyre.
    pub fn is_nominal(&self) -> bool {
        *self == TyreShape::default()
    }

    /// `car` with these tyres.
    pub fn apply(&self, car: &CarParams) -> CarParams {
        let mut c = car.clone();
        for t in [&mut c.front, &mut c.rear] {
            t.b *= self.b;
            t.c *= self.c;
        }
        c
    }
}

/// What the plant becomes at the shift: the regime, how it gets there, the tyre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Condition {
    /// The regime after the shift (at the ramp's end; on the patch).
    pub regime: Regime,
    /// Step, ramp or patch.
    pub change: Change,
    /// The tyre after the shift (on the patch).
    pub tyre: TyreShape,
}

/// The largest scale of a tyre factor (`B`, `C`): a shape factor beyond 2 is no tyre any more.
pub const MAX_TYRE_SCALE: f64 = 2.0;

impl Condition {
    /// A step to `regime` with the car's own tyre.
    pub fn step(regime: Regime) -> Self {
        Condition { regime, change: Change::Step, tyre: TyreShape::default() }
    }

    /// Parses a condition (module docs); the regime before the shift is nominal. Errors name
    /// the part and say what was expected.
    pub fn parse(text: &str) -> Result<Self, crate::Error> {
        const FIELD: &str = "scenario";
        let text = text.trim();
        let bad = |part: &str, expected: &str| crate::Error::setting(FIELD, part, expected);
        let (kind, rest) = match text.split_once(':') {
            Some((k @ ("ramp" | "patch"), rest)) => (k, rest),
            Some((k, _)) if !k.contains('=') => {
                return Err(crate::Error::unknown("scenario form", k, "ramp:..., patch:... or a regime"))
            }
            _ => ("step", text),
        };
        let (fields, tail) = match kind {
            "step" => (rest, None),
            _ => match rest.split_once(':') {
                Some((f, t)) => (f, Some(t.trim())),
                None => {
                    let form = if kind == "ramp" { "ramp:mu=1->0.4:5" } else { "patch:mu=0.5:s=6..11" };
                    return Err(bad(text, &format!("{kind}: its fields, then `:` and its extent ({form})")));
                }
            },
        };
        let mut regime = Regime::NOMINAL;
        let mut tyre = TyreShape::default();
        let entries = crate::util::list::key_values(fields, FIELD)?;
        if entries.is_empty() {
            return Err(bad(text, "at least one of mu, mass, drag, b, c (e.g. mu=0.35,mass=1.3)"));
        }
        for (key, value) in entries {
            let part = format!("{key}={}", value.unwrap_or(""));
            let value = value.ok_or_else(|| bad(&part, "key=value"))?;
            // a ramp may spell where it starts: it must be the regime before the shift
            let value = match value.split_once("->") {
                Some((from, to)) if kind == "ramp" => {
                    let from_v = number(from, &part)?;
                    let before = match key {
                        "mu" => Regime::NOMINAL.mu,
                        "mass" => Regime::NOMINAL.mass,
                        "drag" => Regime::NOMINAL.drag,
                        _ => 1.0,
                    };
                    if from_v != before {
                        return Err(bad(
                            &part,
                            &format!("a ramp from the regime before the shift ({key} {before})"),
                        ));
                    }
                    to
                }
                Some(_) => return Err(bad(&part, "a single value (`from->to` is a ramp's)")),
                None => value,
            };
            let v = number(value, &part)?;
            let (max, slot) = match key {
                "mu" => (Regime::MAX_SCALE, &mut regime.mu),
                "mass" => (Regime::MAX_SCALE, &mut regime.mass),
                "drag" => (Regime::MAX_SCALE, &mut regime.drag),
                "b" => (MAX_TYRE_SCALE, &mut tyre.b),
                "c" => (MAX_TYRE_SCALE, &mut tyre.c),
                other => return Err(crate::Error::unknown("scenario field", other, "mu, mass, drag, b, c")),
            };
            let min = if max == MAX_TYRE_SCALE { 0.2 } else { 0.0 };
            if !(v > min && v <= max) {
                let open = if min == 0.0 { "(0" } else { "(0.2" };
                return Err(bad(&part, &format!("{key} in {open}, {max}] (a scale of the car's own)")));
            }
            *slot = v;
        }
        let change = match (kind, tail) {
            ("ramp", Some(t)) => {
                let over_s = number(t, t)?;
                if !(over_s > 0.0 && over_s <= 3600.0) {
                    return Err(bad(t, "a ramp's length in (0, 3600] s"));
                }
                Change::Ramp { over_s }
            }
            ("patch", Some(t)) => {
                let range = t.strip_prefix("s=").ok_or_else(|| bad(t, "s=FROM..TO, in m of arc length"))?;
                let (a, b) =
                    range.split_once("..").ok_or_else(|| bad(t, "s=FROM..TO, in m of arc length"))?;
                let (from_m, to_m) = (number(a, t)?, number(b, t)?);
                if from_m < 0.0 {
                    return Err(bad(t, "a patch starting at s >= 0 m"));
                }
                if to_m <= from_m {
                    return Err(bad(t, "a patch of positive length (FROM < TO)"));
                }
                Change::Patch { from_m, to_m }
            }
            _ => Change::Step,
        };
        Ok(Condition { regime, change, tyre })
    }

    /// The condition as [`Condition::parse`] reads it back (the fields that differ from nominal,
    /// in the order mu, mass, drag, b, c; a value's shortest exact form).
    pub fn name(&self) -> String {
        let ramp = matches!(self.change, Change::Ramp { .. });
        let mut fields = Vec::new();
        for (key, v, before) in [
            ("mu", self.regime.mu, Regime::NOMINAL.mu),
            ("mass", self.regime.mass, Regime::NOMINAL.mass),
            ("drag", self.regime.drag, Regime::NOMINAL.drag),
            ("b", self.tyre.b, 1.0),
            ("c", self.tyre.c, 1.0),
        ] {
            if v != before {
                fields.push(if ramp { format!("{key}={before}->{v}") } else { format!("{key}={v}") });
            }
        }
        if fields.is_empty() {
            fields.push(if ramp { "mu=1->1".into() } else { "mu=1".into() });
        }
        let fields = fields.join(",");
        match self.change {
            Change::Step => fields,
            Change::Ramp { over_s } => format!("ramp:{fields}:{over_s}"),
            Change::Patch { from_m, to_m } => format!("patch:{fields}:s={from_m}..{to_m}"),
        }
    }

    /// Checks the condition against the track it is driven on: a patch must lie on it.
    pub fn check_on(&self, track_length: f64) -> Result<(), crate::Error> {
        if let Change::Patch { from_m, to_m } = self.change {
            if to_m > track_length {
                return Err(crate::Error::setting(
                    "scenario",
                    self.name(),
                    format!("a patch on the track: s in [0, {track_length:.3}] m (the track's length)"),
                ));
            }
            if to_m - from_m >= track_length {
                return Err(crate::Error::setting(
                    "scenario",
                    self.name(),
                    "a patch shorter than the track (a patch over the whole lap is a step)",
                ));
            }
        }
        Ok(())
    }

    /// The plant's regime at time `t` and arc length `s` (m), before the shift at `at` `before`,
    /// and whether the shifted tyre is on.
    pub fn at(&self, before: &Regime, at: f64, t: f64, s: f64) -> (Regime, bool) {
        if t < at {
            return (*before, false);
        }
        match self.change {
            Change::Step => (self.regime, true),
            Change::Ramp { over_s } => {
                let f = ((t - at) / over_s).clamp(0.0, 1.0);
                let lerp = |a: f64, b: f64| a + f * (b - a);
                let r = Regime {
                    mu: lerp(before.mu, self.regime.mu),
                    mass: lerp(before.mass, self.regime.mass),
                    drag: lerp(before.drag, self.regime.drag),
                };
                (r, true)
            }
            Change::Patch { from_m, to_m } => {
                if (from_m..to_m).contains(&s) {
                    (self.regime, true)
                } else {
                    (*before, false)
                }
            }
        }
    }
}

fn number(text: &str, part: &str) -> Result<f64, crate::Error> {
    text.trim().parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
        crate::Error::setting("scenario", part, format!("a finite number, not `{}`", text.trim()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_parses_and_its_name_reads_back() {
        for (text, want) in [
            ("mu=0.35,mass=1.3", Condition::step(Regime { mu: 0.35, mass: 1.3, drag: 1.0 })),
            (
                "ramp:mu=1->0.4:5",
                Condition {
                    regime: Regime { mu: 0.4, ..Regime::NOMINAL },
                    change: Change::Ramp { over_s: 5.0 },
                    tyre: TyreShape::default(),
                },
            ),
            (
                "patch:mu=0.5:s=6..11",
                Condition {
                    regime: Regime::WET,
                    change: Change::Patch { from_m: 6.0, to_m: 11.0 },
                    tyre: TyreShape::default(),
                },
            ),
            ("c=0.8", Condition { tyre: TyreShape { b: 1.0, c: 0.8 }, ..Condition::step(Regime::NOMINAL) }),
        ] {
            let c = Condition::parse(text).unwrap();
            assert_eq!(c, want, "{text}");
            assert_eq!(Condition::parse(&c.name()).unwrap(), c, "{text} -> {}", c.name());
        }
        assert_eq!(Condition::parse("ramp:mu=0.4:5").unwrap().name(), "ramp:mu=1->0.4:5");
    }

    #[test]
    fn degenerate_conditions_are_refused_by_name() {
        for (text, names) in [
            ("ramp:mu=1->0.4:0", "(0, 3600]"),
            ("ramp:mu=1->0.4:-2", "(0, 3600]"),
            ("ramp:mu=0.8->0.4:5", "regime before"),
            ("patch:mu=0.5:s=11..6", "positive length"),
            ("patch:mu=0.5:s=6..6", "positive length"),
            ("patch:mu=0.5:s=-1..6", "s >= 0"),
            ("patch:mu=0.5", "extent"),
            ("mu=0", "mu in (0"),
            ("mu=11", "mu in (0"),
            ("mu=nan", "finite number"),
            ("mu=0.5,mu=0.4", "given twice"),
            ("b=5", "b in (0.2"),
            ("grip=2", "mu, mass, drag, b, c"),
            ("storm:mu=0.3", "ramp:..., patch:..."),
            ("mu=0.5->0.3", "single value"),
        ] {
            let e = Condition::parse(text).unwrap_err().to_string();
            assert!(e.contains(names), "{text}: {e}");
        }
    }

    #[test]
    fn regime_in_time_and_space() {
        let n = Regime::NOMINAL;
        let ramp = Condition::parse("ramp:mu=0.4,mass=1.2:5").unwrap();
        assert_eq!(ramp.at(&n, 10.0, 9.99, 0.0).0, n);
        let (mid, _) = ramp.at(&n, 10.0, 12.5, 0.0);
        assert!((mid.mu - 0.7).abs() < 1e-12 && (mid.mass - 1.1).abs() < 1e-12);
        assert_eq!(ramp.at(&n, 10.0, 20.0, 0.0).0, Regime { mu: 0.4, mass: 1.2, drag: 1.0 });
        let patch = Condition::parse("patch:mu=0.5:s=6..11").unwrap();
        assert_eq!(patch.at(&n, 10.0, 5.0, 7.0).0, n, "before the shift");
        assert_eq!(patch.at(&n, 10.0, 15.0, 7.0), (Regime::WET, true));
        assert_eq!(patch.at(&n, 10.0, 15.0, 11.0), (n, false));
        assert!(patch.check_on(12.0).is_ok());
        assert!(patch.check_on(10.0).unwrap_err().to_string().contains("track's length"));
        let tyre = Condition::parse("b=1.2").unwrap();
        let car = CarParams::orca();
        let worn = tyre.tyre.apply(&car);
        assert_eq!(worn.front.b, 1.2 * car.front.b);
        assert_eq!(worn.rear.c, car.rear.c);
    }
}
