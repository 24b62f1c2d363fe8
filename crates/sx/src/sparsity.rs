//! Structural sparsity patterns on bitsets (no cap on the number of variables).

use serde::{Deserialize, Serialize};

/// A growable set of small integers, one bit each.
#[derive(Clone, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct BitSet {
    words: Vec<u64>,
}

impl BitSet {
    /// An empty set with room for `n` elements.
    pub fn with_capacity(n: usize) -> Self {
        BitSet { words: vec![0; n.div_ceil(64)] }
    }

    pub fn insert(&mut self, i: usize) {
        let w = i / 64;
        if w >= self.words.len() {
            self.words.resize(w + 1, 0);
        }
        self.words[w] |= 1 << (i % 64);
    }

    pub fn contains(&self, i: usize) -> bool {
        self.words.get(i / 64).is_some_and(|w| w >> (i % 64) & 1 == 1)
    }

    /// `self |= other`.
    pub fn union_with(&mut self, other: &BitSet) {
        if other.words.len() > self.words.len() {
            self.words.resize(other.words.len(), 0);
        }
        for (a, b) in self.words.iter_mut().zip(&other.words) {
            *a |= b;
        }
    }

    pub fn len(&self) -> usize {
        self.words.iter().map(|w| w.count_ones() as usize).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|&w| w == 0)
    }

    /// The elements in increasing order.
    pub fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.words.iter().enumerate().flat_map(|(k, &w)| {
            let mut w = w;
            std::iter::from_fn(move || {
                if w == 0 {
                    return None;
                }
                let b = w.trailing_zeros() as usize;
                w &= w - 1;
                Some(64 * k + b)
            })
        })
    }
}

/// The structural pattern of an `nrow x ncol` matrix, one bitset per row.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Sparsity {
    pub nrow: usize,
    pub ncol: usize,
    pub rows: Vec<BitSet>,
}

impl Sparsity {
    /// The all-zero pattern.
    pub fn empty(nrow: usize, ncol: usize) -> Self {
        Sparsity { nrow, ncol, rows: vec![BitSet::with_capacity(ncol); nrow] }
    }

    /// The dense pattern.
    pub fn dense(nrow: usize, ncol: usize) -> Self {
        let mut s = Self::empty(nrow, ncol);
        for r in &mut s.rows {
            for j in 0..ncol {
                r.insert(j);
            }
        }
        s
    }

    pub fn contains(&self, i: usize, j: usize) -> bool {
        self.rows[i].contains(j)
    }

    /// Number of structural non-zeros.
    pub fn nnz(&self) -> usize {
        self.rows.iter().map(BitSet::len).sum()
    }

    /// `nnz / (nrow ncol)`.
    pub fn density(&self) -> f64 {
        if self.nrow * self.ncol == 0 {
            0.0
        } else {
            self.nnz() as f64 / (self.nrow * self.ncol) as f64
        }
    }

    /// The non-zeros as `(row, col)` in row-major order.
    pub fn triplets(&self) -> Vec<(usize, usize)> {
        self.rows.iter().enumerate().flat_map(|(i, r)| r.iter().map(move |j| (i, j))).collect()
    }

    /// The pattern restricted to the lower triangle (`j <= i`), e.g. of a symmetric Hessian.
    pub fn lower(&self) -> Self {
        let mut s = Self::empty(self.nrow, self.ncol);
        for (i, j) in self.triplets() {
            if j <= i {
                s.rows[i].insert(j);
            }
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bitset_beyond_one_word() {
        let mut b = BitSet::default();
        for i in [0, 63, 64, 130, 1000] {
            b.insert(i);
        }
        assert_eq!(b.iter().collect::<Vec<_>>(), vec![0, 63, 64, 130, 1000]);
        assert!(b.contains(1000) && !b.contains(999));
        assert_eq!(b.len(), 5);
        let mut c = BitSet::with_capacity(10);
        c.insert(5);
        c.union_with(&b);
        assert_eq!(c.len(), 6);
    }
}
