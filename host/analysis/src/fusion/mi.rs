//! Mutual information from a joint histogram with linear (bilinear-in-value) Parzen binning
//! of the moving image, so the objective varies continuously with the transform.

/// A joint histogram: `fixed` bins (integer) x `moving` bins (fractional, split linearly).
#[derive(Debug, Clone)]
pub struct JointHistogram {
    fixed_bins: usize,
    moving_bins: usize,
    counts: Vec<f64>,
    total: f64,
}

impl JointHistogram {
    /// An empty histogram; each bin count is at least 1.
    pub fn new(fixed_bins: usize, moving_bins: usize) -> Self {
        let (fixed_bins, moving_bins) = (fixed_bins.max(1), moving_bins.max(1));
        Self {
            fixed_bins,
            moving_bins,
            counts: vec![0.0; fixed_bins * moving_bins],
            total: 0.0,
        }
    }

    /// Empties the histogram.
    pub fn clear(&mut self) {
        self.counts.iter_mut().for_each(|c| *c = 0.0);
        self.total = 0.0;
    }

    /// Number of moving bins.
    pub fn moving_bins(&self) -> usize {
        self.moving_bins
    }

    /// Adds one sample: fixed bin `f`, moving value `m` in `[0, moving_bins − 1]`.
    #[inline]
    pub fn add(&mut self, f: usize, m: f32) {
        let f = f.min(self.fixed_bins - 1);
        let top = (self.moving_bins - 1) as f32;
        let m = if m.is_finite() {
            m.clamp(0.0, top)
        } else {
            0.0
        };
        let m0 = (m as usize).min(self.moving_bins.saturating_sub(2));
        let w1 = f64::from(m - m0 as f32);
        let row = f * self.moving_bins;
        self.counts[row + m0] += 1.0 - w1;
        if m0 + 1 < self.moving_bins {
            self.counts[row + m0 + 1] += w1;
        }
        self.total += 1.0;
    }

    /// Replaces the counts with the element-wise sum of `blocks` (consecutive copies of a
    /// histogram's counts, row-major, as accumulated by a caller that keeps several copies
    /// to break store-to-load dependency chains) and sets the sample total. Extra trailing
    /// values that do not fill a whole copy are ignored.
    pub fn set_from_copies(&mut self, blocks: &[f64], total: f64) {
        self.counts.iter_mut().for_each(|c| *c = 0.0);
        for block in blocks.chunks_exact(self.counts.len()) {
            for (c, b) in self.counts.iter_mut().zip(block) {
                *c += b;
            }
        }
        self.total = total;
    }

    /// Samples added.
    pub fn total(&self) -> f64 {
        self.total
    }

    /// Mutual information in nats (0 for an empty histogram).
    pub fn mutual_information(&self) -> f64 {
        if self.total <= 0.0 {
            return 0.0;
        }
        let inv = 1.0 / self.total;
        let mut pf = vec![0.0; self.fixed_bins];
        let mut pm = vec![0.0; self.moving_bins];
        for (row, pf_f) in self
            .counts
            .chunks_exact(self.moving_bins)
            .zip(pf.iter_mut())
        {
            for (c, pm_m) in row.iter().zip(pm.iter_mut()) {
                *pf_f += c;
                *pm_m += c;
            }
        }
        let mut mi = 0.0;
        for (row, &cf) in self.counts.chunks_exact(self.moving_bins).zip(&pf) {
            if cf <= 0.0 {
                continue;
            }
            for (&c, &cm) in row.iter().zip(&pm) {
                if c > 0.0 {
                    // p log(p / (pf pm)) with counts: c/N · ln(c N / (cf cm)).
                    mi += c * (c * self.total / (cf * cm)).ln();
                }
            }
        }
        (mi * inv).max(0.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn independent_is_zero_identical_is_entropy() {
        let mut h = JointHistogram::new(4, 4);
        for f in 0..4 {
            for m in 0..4 {
                h.add(f, m as f32);
            }
        }
        assert!(h.mutual_information().abs() < 1e-12);
        let mut h = JointHistogram::new(4, 4);
        for f in 0..4 {
            h.add(f, f as f32);
        }
        // Uniform over 4 values: MI = H = ln 4.
        assert!((h.mutual_information() - 4f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn parzen_split_is_continuous() {
        let mut a = JointHistogram::new(2, 2);
        a.add(0, 0.0);
        a.add(1, 1.0);
        let mut b = JointHistogram::new(2, 2);
        b.add(0, 0.01);
        b.add(1, 0.99);
        assert!((a.mutual_information() - b.mutual_information()).abs() < 0.1);
        assert!(a.mutual_information() > b.mutual_information());
    }
}
