//! Powell's direction-set minimiser with Brent's line search (after Numerical Recipes §10.2,
//! §10.7): derivative-free, which suits a histogram-based mutual information.

/// Settings of [`minimize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PowellOptions {
    /// Stop when an iteration improves `f` by less than this fraction.
    pub ftol: f64,
    /// Brent line-search tolerance, in parameter units.
    pub line_tol: f64,
    /// Maximum Powell iterations (each is one line search per direction).
    pub max_iterations: usize,
    /// Maximum function evaluations per line search.
    pub max_line_evals: usize,
    /// Largest step the bracketing may take along a direction, in parameter units.
    pub max_step: f64,
}

impl Default for PowellOptions {
    fn default() -> Self {
        Self {
            ftol: 1e-5,
            line_tol: 0.02,
            max_iterations: 12,
            max_line_evals: 30,
            max_step: 8.0,
        }
    }
}

/// Result of [`minimize`].
#[derive(Debug, Clone, PartialEq)]
pub struct PowellResult {
    /// Best point found.
    pub x: Vec<f64>,
    /// Function value there.
    pub f: f64,
    /// Powell iterations done.
    pub iterations: usize,
    /// Function evaluations done.
    pub evaluations: usize,
}

struct Counter<'a, F: FnMut(&[f64]) -> f64> {
    f: &'a mut F,
    evals: usize,
}

impl<F: FnMut(&[f64]) -> f64> Counter<'_, F> {
    fn eval(&mut self, x: &[f64]) -> f64 {
        self.evals += 1;
        let v = (self.f)(x);
        // A NaN objective must never win a comparison.
        if v.is_nan() {
            f64::INFINITY
        } else {
            v
        }
    }
}

/// Minimises along `x + a·dir`; returns (a, f) of the best point found.
fn line_search<F: FnMut(&[f64]) -> f64>(
    fc: &mut Counter<'_, F>,
    x: &[f64],
    dir: &[f64],
    f0: f64,
    o: &PowellOptions,
) -> (f64, f64) {
    let budget_end = fc.evals + o.max_line_evals;
    let mut buf = x.to_vec();
    let mut at = |fc: &mut Counter<'_, F>, a: f64| {
        for ((b, xi), di) in buf.iter_mut().zip(x).zip(dir) {
            *b = xi + a * di;
        }
        fc.eval(&buf)
    };
    // Bracket: golden expansion from the unit step, capped at max_step.
    const GOLD: f64 = 1.618_034;
    let (mut a, mut fa) = (0.0, f0);
    let (mut b, mut fb) = (1.0, at(fc, 1.0));
    if fb > fa {
        let (fm, am) = (at(fc, -1.0), -1.0);
        if fm < fa {
            b = am;
            fb = fm;
        } else {
            // The minimum is inside (-1, 1): fall through to Brent on that interval.
            return brent(fc, &mut at, -1.0, 0.0, 1.0, f0, o, budget_end);
        }
    }
    let mut c = b + GOLD * (b - a);
    let mut fcv = at(fc, c);
    while fcv < fb && c.abs() < o.max_step && fc.evals < budget_end {
        a = b;
        fa = fb;
        b = c;
        fb = fcv;
        c = b + GOLD * (b - a);
        fcv = at(fc, c);
    }
    let _ = fa;
    if fcv < fb {
        return (c, fcv);
    }
    let (lo, hi) = if a < c { (a, c) } else { (c, a) };
    brent(fc, &mut at, lo, b, hi, fb, o, budget_end)
}

/// Brent's method on `[lo, hi]` with an interior point `mid` of value `fmid`.
#[allow(clippy::too_many_arguments)]
fn brent<F: FnMut(&[f64]) -> f64, A: FnMut(&mut Counter<'_, F>, f64) -> f64>(
    fc: &mut Counter<'_, F>,
    at: &mut A,
    lo: f64,
    mid: f64,
    hi: f64,
    fmid: f64,
    o: &PowellOptions,
    budget_end: usize,
) -> (f64, f64) {
    const CGOLD: f64 = 0.381_966;
    let (mut a, mut b) = (lo, hi);
    let (mut x, mut w, mut v) = (mid, mid, mid);
    let (mut fx, mut fw, mut fv) = (fmid, fmid, fmid);
    let (mut d, mut e) = (0.0f64, 0.0f64);
    while fc.evals < budget_end {
        let xm = 0.5 * (a + b);
        let tol1 = o.line_tol * 0.5 + 1e-10;
        let tol2 = 2.0 * tol1;
        if (x - xm).abs() <= tol2 - 0.5 * (b - a) {
            break;
        }
        let mut golden = true;
        if e.abs() > tol1 {
            // Parabolic step through x, w, v.
            let r = (x - w) * (fx - fv);
            let mut q = (x - v) * (fx - fw);
            let mut p = (x - v) * q - (x - w) * r;
            q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            }
            q = q.abs();
            let etemp = e;
            e = d;
            if !(p.abs() >= (0.5 * q * etemp).abs() || p <= q * (a - x) || p >= q * (b - x)) {
                d = p / q;
                let u = x + d;
                if u - a < tol2 || b - u < tol2 {
                    d = tol1.copysign(xm - x);
                }
                golden = false;
            }
        }
        if golden {
            e = if x >= xm { a - x } else { b - x };
            d = CGOLD * e;
        }
        let u = if d.abs() >= tol1 {
            x + d
        } else {
            x + tol1.copysign(d)
        };
        let fu = at(fc, u);
        if fu <= fx {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            v = w;
            fv = fw;
            w = x;
            fw = fx;
            x = u;
            fx = fu;
        } else {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if fu <= fw || w == x {
                v = w;
                fv = fw;
                w = u;
                fw = fu;
            } else if fu <= fv || v == x || v == w {
                v = u;
                fv = fu;
            }
        }
    }
    (x, fx)
}

/// Minimises `f` from `x0` with initial directions `dirs` (scaled unit vectors).
pub fn minimize<F: FnMut(&[f64]) -> f64>(
    mut f: F,
    x0: &[f64],
    dirs: Vec<Vec<f64>>,
    o: &PowellOptions,
) -> PowellResult {
    let mut fc = Counter {
        f: &mut f,
        evals: 0,
    };
    let n = x0.len();
    let mut x = x0.to_vec();
    let mut fx = fc.eval(&x);
    let mut dirs = dirs;
    let mut iterations = 0;
    while iterations < o.max_iterations {
        iterations += 1;
        let (x_start, f_start) = (x.clone(), fx);
        let (mut big_i, mut big_drop) = (0, 0.0);
        for (i, d) in dirs.iter().enumerate() {
            let before = fx;
            let (a, fa) = line_search(&mut fc, &x, d, fx, o);
            if fa < fx {
                for (xi, di) in x.iter_mut().zip(d) {
                    *xi += a * di;
                }
                fx = fa;
            }
            if before - fx > big_drop {
                big_drop = before - fx;
                big_i = i;
            }
        }
        if 2.0 * (f_start - fx) <= o.ftol * (f_start.abs() + fx.abs()) + 1e-20 {
            break;
        }
        // Powell's update: try the net displacement as a new direction.
        let disp: Vec<f64> = x.iter().zip(&x_start).map(|(a, b)| a - b).collect();
        let ext: Vec<f64> = x.iter().zip(&disp).map(|(a, d)| a + d).collect();
        let fe = fc.eval(&ext);
        if fe < f_start {
            let t = 2.0 * (f_start - 2.0 * fx + fe) * (f_start - fx - big_drop).powi(2)
                - big_drop * (f_start - fe).powi(2);
            if t < 0.0 {
                let (a, fa) = line_search(&mut fc, &x, &disp, fx, o);
                if fa < fx {
                    for (xi, di) in x.iter_mut().zip(&disp) {
                        *xi += a * di;
                    }
                    fx = fa;
                }
                if n > 0 {
                    dirs[big_i] = dirs[n - 1].clone();
                    dirs[n - 1] = disp;
                }
            }
        }
    }
    PowellResult {
        x,
        f: fx,
        iterations,
        evaluations: fc.evals,
    }
}

/// Unit directions scaled by `steps`.
pub fn axis_directions(steps: &[f64]) -> Vec<Vec<f64>> {
    (0..steps.len())
        .map(|i| {
            let mut d = vec![0.0; steps.len()];
            d[i] = steps[i];
            d
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimises_a_rotated_quadratic() {
        let f = |x: &[f64]| {
            let (a, b) = (x[0] - 3.0, x[1] + 1.0);
            (a + 0.8 * b).powi(2) + 4.0 * (a - 0.5 * b).powi(2) + 2.0
        };
        let r = minimize(
            f,
            &[0.0, 0.0],
            axis_directions(&[1.0, 1.0]),
            &PowellOptions {
                line_tol: 1e-6,
                ftol: 1e-12,
                max_iterations: 50,
                ..Default::default()
            },
        );
        assert!(
            (r.x[0] - 3.0).abs() < 1e-3 && (r.x[1] + 1.0).abs() < 1e-3,
            "{r:?}"
        );
        assert!((r.f - 2.0).abs() < 1e-6);
    }

    #[test]
    fn minimises_rosenbrock_roughly() {
        let f = |x: &[f64]| (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2);
        let r = minimize(
            f,
            &[-1.0, 1.5],
            axis_directions(&[0.5, 0.5]),
            &PowellOptions {
                line_tol: 1e-6,
                ftol: 1e-14,
                max_iterations: 200,
                max_line_evals: 100,
                max_step: 10.0,
            },
        );
        assert!(
            (r.x[0] - 1.0).abs() < 1e-2 && (r.x[1] - 1.0).abs() < 2e-2,
            "{r:?}"
        );
    }
}
