//! The built-in circuit, so that the default run needs no data files.

use super::Track;

/// A piece of the circuit: a straight of some length, or an arc of some radius and signed turn
/// (positive = left, rad).
#[derive(Clone, Copy)]
enum Piece {
    Straight(f64),
    Arc(f64, f64),
}

/// Sampling step of the centre points, m.
const DS: f64 = 0.02;
/// Track width, m (as the ETHZ track).
const WIDTH: f64 = 0.37;

/// The first half of the circuit; it turns by exactly pi. The second half repeats it, which is the
/// first half rotated by pi about the circuit's centre, so the loop closes by construction.
fn half() -> [Piece; 8] {
    use std::f64::consts::{FRAC_PI_2, PI};
    use Piece::*;
    [
        Straight(3.8),
        Arc(0.5, FRAC_PI_2),
        Straight(0.5),
        Arc(0.2, PI),
        Straight(0.3),
        Arc(0.25, -PI),
        Straight(1.5),
        Arc(0.4, FRAC_PI_2),
    ]
}

/// Samples the pieces with spacing close to [`DS`], starting at the origin heading east.
pub(super) fn circuit() -> Track {
    let (mut x, mut y, mut th) = (0.0f64, 0.0f64, 0.0f64);
    let mut pts = vec![[x, y]];
    for piece in half().iter().chain(half().iter()) {
        match *piece {
            Piece::Straight(len) => {
                let n = (len / DS).round().max(1.0) as usize;
                for _ in 0..n {
                    x += len / n as f64 * th.cos();
                    y += len / n as f64 * th.sin();
                    pts.push([x, y]);
                }
            }
            Piece::Arc(r, turn) => {
                let n = (r * turn.abs() / DS).round().max(1.0) as usize;
                let sg = turn.signum();
                let (cx, cy) = (x - sg * r * th.sin(), y + sg * r * th.cos());
                let th0 = th;
                for k in 1..=n {
                    th = th0 + turn * k as f64 / n as f64;
                    x = cx + sg * r * th.sin();
                    y = cy - sg * r * th.cos();
                    pts.push([x, y]);
                }
            }
        }
    }
    // the last point closes the loop onto the first
    pts.pop();
    let widths = vec![WIDTH; pts.len()];
    Track::with_width("builtin".into(), pts, &widths)
}
