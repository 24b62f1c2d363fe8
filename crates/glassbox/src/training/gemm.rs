//! The dense matrix product of batched MLP training, `C += A B`, register-blocked.
//!
//! `A` is `m x k` read through strides (`A(r, p) = a[r * ars + p * aks]`, so a transposed operand
//! costs nothing), `B` is `k x n` and `C` is `m x n`, both row-major. A `4 x 8` tile of `C` stays
//! in registers while `p` runs (eight 4-wide vectors on AVX2), so each loaded element of `B`
//! serves four multiply-adds. Every entry is summed in the order `C + A(r,0) B(0,c) + A(r,1)
//! B(1,c) + ...`, exactly the order of the plain triple loop, so the result does not depend on
//! the blocking (checked bit for bit in the tests).

const MR: usize = 4;
const NR: usize = 8;

/// A matrix read through strides: entry `(r, p)` is `data[r * rs + p * ks]`.
#[derive(Clone, Copy)]
pub(crate) struct Strided<'a> {
    pub data: &'a [f64],
    pub rs: usize,
    pub ks: usize,
}

impl<'a> Strided<'a> {
    /// Row-major with `cols` columns.
    pub fn rows(data: &'a [f64], cols: usize) -> Self {
        Strided { data, rs: cols, ks: 1 }
    }
    /// The transpose of a row-major matrix with `cols` columns.
    pub fn transposed(data: &'a [f64], cols: usize) -> Self {
        Strided { data, rs: 1, ks: cols }
    }
}

/// `C += A B` (`m x k` times `k x n`; see the module docs for the layouts).
#[inline(always)]
pub(crate) fn gemm_acc((m, n, k): (usize, usize, usize), a: Strided<'_>, b: &[f64], c: &mut [f64]) {
    let Strided { data: a, rs: ars, ks: aks } = a;
    if m == 0 || n == 0 {
        return;
    }
    assert!(b.len() >= k * n && c.len() >= m * n, "gemm: B or C too short");
    if k > 0 {
        assert!(a.len() > (m - 1) * ars + (k - 1) * aks, "gemm: A too short");
    }
    let (m_full, n_full) = (m - m % MR, n - n % NR);
    let mut r0 = 0;
    while r0 < m_full {
        let mut c0 = 0;
        while c0 < n_full {
            let mut acc = [[0.0; NR]; MR];
            for i in 0..MR {
                acc[i].copy_from_slice(&c[(r0 + i) * n + c0..(r0 + i) * n + c0 + NR]);
            }
            for p in 0..k {
                let bp: &[f64; NR] = b[p * n + c0..p * n + c0 + NR].try_into().expect("NR wide");
                for i in 0..MR {
                    // SAFETY: r0 + i < m and p < k, and `a` covers (m-1) ars + (k-1) aks (asserted)
                    let av = unsafe { *a.get_unchecked((r0 + i) * ars + p * aks) };
                    for j in 0..NR {
                        acc[i][j] += av * bp[j];
                    }
                }
            }
            for i in 0..MR {
                c[(r0 + i) * n + c0..(r0 + i) * n + c0 + NR].copy_from_slice(&acc[i]);
            }
            c0 += NR;
        }
        for r in r0..r0 + MR {
            edge_columns(r, (n_full, n, k), Strided { data: a, rs: ars, ks: aks }, b, c);
        }
        r0 += MR;
    }
    for r in m_full..m {
        // one row: 8-wide tiles, then the edge
        let mut c0 = 0;
        while c0 < n_full {
            let mut acc = [0.0; NR];
            acc.copy_from_slice(&c[r * n + c0..r * n + c0 + NR]);
            for p in 0..k {
                let av = a[r * ars + p * aks];
                for (x, bv) in acc.iter_mut().zip(&b[p * n + c0..p * n + c0 + NR]) {
                    *x += av * bv;
                }
            }
            c[r * n + c0..r * n + c0 + NR].copy_from_slice(&acc);
            c0 += NR;
        }
        edge_columns(r, (n_full, n, k), Strided { data: a, rs: ars, ks: aks }, b, c);
    }
}

/// Row `r` of `C += A B`, columns `c_from..n`, one entry at a time.
#[inline(always)]
fn edge_columns(r: usize, (c_from, n, k): (usize, usize, usize), a: Strided<'_>, b: &[f64], c: &mut [f64]) {
    for col in c_from..n {
        let mut s = c[r * n + col];
        for p in 0..k {
            s += a.data[r * a.rs + p * a.ks] * b[p * n + col];
        }
        c[r * n + col] = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    /// Against the plain triple loop in the same summation order: equal bits, over sizes that
    /// hit every tile edge, with A plain and transposed.
    #[test]
    fn blocked_product_equals_the_triple_loop_bit_for_bit() {
        let mut rng = Rng::new(3);
        for (m, n, k) in
            [(1, 1, 1), (4, 8, 5), (7, 3, 64), (13, 64, 64), (64, 5, 9), (9, 17, 0), (256, 64, 3)]
        {
            let a: Vec<f64> = (0..m * k).map(|_| rng.normal()).collect();
            let b: Vec<f64> = (0..k * n).map(|_| rng.normal()).collect();
            let c0: Vec<f64> = (0..m * n).map(|_| rng.normal()).collect();
            for transposed in [false, true] {
                let sa = if transposed { Strided::transposed(&a, m) } else { Strided::rows(&a, k) };
                let (ars, aks) = (sa.rs, sa.ks);
                let mut want = c0.clone();
                for r in 0..m {
                    for col in 0..n {
                        for p in 0..k {
                            want[r * n + col] += a[r * ars + p * aks] * b[p * n + col];
                        }
                    }
                }
                let mut got = c0.clone();
                gemm_acc((m, n, k), sa, &b, &mut got);
                assert!(
                    got.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits()),
                    "{m}x{n}x{k} transposed={transposed}"
                );
            }
        }
    }
}
