//! The normal equations of the turbulence weights of every exposure (`super` module docs):
//! `H w = b` with `H = I / w^2 + sum_g R_g' Q_g R_g`, one group `g` per fiducial sighting
//! (`Q = 1 / sigma^2`) and per robot track (`Q` its marginalised precision over its
//! exposures), solved by preconditioned conjugate gradients.
//!
//! `H` is never formed: applying it costs one pass over every sighting's taps
//! ([`crate::reconfig::field::Tap`], ~28 bumps, both axes at once) to evaluate the fields at
//! the sighting, the group's small `Q` product, and one pass to scatter back. The groups are
//! split over the machine's cores (each thread scatters into its own copy of the output, which
//! are then summed: the weights of a WST exposure are ~4,600 numbers, the sightings 33,000).

use std::ops::Range;

use crate::reconfig::field::{
    Run, Tap, conjugate_gradients, field_at_runs, scatter_runs, scatter_taps,
};

/// Fewest sightings worth a thread of their own in one product (~28 taps each, ~0.1 ms of
/// work per thousand sightings against a thread's start and join).
const MIN_SIGHTINGS_PER_THREAD: usize = 2_000;

/// One sighting in the system: its exposure's weight offset and its taps.
#[derive(Debug, Clone, Copy)]
struct Term {
    offset: usize,
    exposure: usize,
    start: usize,
    len: usize,
    runs: [u32; 2],
}

/// One group of sightings sharing a precision block.
#[derive(Debug, Clone, Copy)]
struct Group {
    first: usize,
    m: usize,
    q: usize,
}

/// The system of one solve.
pub(super) struct NormalEquations<'a> {
    taps: &'a [Tap],
    runs: &'a [Run],
    y_shift: u32,
    /// Weights per exposure.
    j: usize,
    exposures: usize,
    prior: f64,
    terms: Vec<Term>,
    groups: Vec<Group>,
    qs: Vec<f64>,
    /// The right-hand side `sum_g R_g' Q_g y_g`.
    pub(super) rhs: Vec<f64>,
    threads: usize,
}

/// A sighting as a group member: exposure, tap range, observed residual.
pub(super) struct Member {
    pub(super) exposure: usize,
    pub(super) taps: Range<usize>,
    pub(super) runs: Range<usize>,
    pub(super) y: [f64; 2],
}

impl<'a> NormalEquations<'a> {
    /// An empty system over `exposures` exposures of `j` weights each, with prior precision
    /// `prior` per weight, applied with `threads` threads.
    pub(super) fn new(
        taps: &'a [Tap],
        runs: &'a [Run],
        y_shift: u32,
        j: usize,
        exposures: usize,
        prior: f64,
        threads: usize,
    ) -> Self {
        Self {
            taps,
            runs,
            y_shift,
            j,
            exposures,
            prior,
            terms: Vec::new(),
            groups: Vec::new(),
            qs: Vec::new(),
            rhs: vec![0.0; j * exposures],
            threads: threads.max(1),
        }
    }

    /// Adds a group of sightings with precision `q` (`m x m`, row-major, `m` = members).
    pub(super) fn add_group(&mut self, members: &[Member], q: &[f64]) {
        let m = members.len();
        if m == 0 || q.len() != m * m {
            return;
        }
        let first = self.terms.len();
        for s in members {
            self.terms.push(Term {
                offset: s.exposure * self.j,
                exposure: s.exposure,
                start: s.taps.start,
                len: s.taps.len(),
                runs: [s.runs.start as u32, s.runs.end as u32],
            });
        }
        self.groups.push(Group {
            first,
            m,
            q: self.qs.len(),
        });
        self.qs.extend_from_slice(q);
        for (o, s) in members.iter().enumerate() {
            let mut u = [0.0; 2];
            for (p, sp) in members.iter().enumerate() {
                u[0] += q[o * m + p] * sp.y[0];
                u[1] += q[o * m + p] * sp.y[1];
            }
            let offset = s.exposure * self.j;
            scatter_taps(
                &self.taps[s.taps.clone()],
                &mut self.rhs,
                offset,
                self.y_shift,
                u,
            );
        }
    }

    fn taps_of(&self, t: &Term) -> &[Tap] {
        self.taps.get(t.start..t.start + t.len).unwrap_or(&[])
    }

    fn runs_of(&self, t: &Term) -> &[Run] {
        self.runs
            .get(t.runs[0] as usize..t.runs[1] as usize)
            .unwrap_or(&[])
    }

    /// `out += sum over groups[range] of R' Q R x`.
    fn apply_groups(&self, range: Range<usize>, x: &[f64], out: &mut [f64], z: &mut Vec<[f64; 2]>) {
        for g in &self.groups[range] {
            let terms = &self.terms[g.first..g.first + g.m];
            let q = &self.qs[g.q..g.q + g.m * g.m];
            z.clear();
            z.extend(
                terms
                    .iter()
                    .map(|t| field_at_runs(self.runs_of(t), self.taps, x, t.offset, self.y_shift)),
            );
            for (o, t) in terms.iter().enumerate() {
                let row = &q[o * g.m..(o + 1) * g.m];
                let mut u = [0.0; 2];
                for (qp, zp) in row.iter().zip(z.iter()) {
                    u[0] += qp * zp[0];
                    u[1] += qp * zp[1];
                }
                scatter_runs(self.runs_of(t), self.taps, out, t.offset, self.y_shift, u);
            }
        }
    }

    /// Contiguous ranges of groups with about the same number of sightings, one per thread
    /// (fewer threads for small systems: a thread costs tens of microseconds per product).
    fn chunks(&self) -> Vec<Range<usize>> {
        let threads = self
            .threads
            .min(self.terms.len().div_ceil(MIN_SIGHTINGS_PER_THREAD))
            .max(1);
        let per = self.terms.len().div_ceil(threads).max(1);
        let mut out = Vec::with_capacity(self.threads);
        let (mut start, mut count) = (0, 0);
        for (i, g) in self.groups.iter().enumerate() {
            count += g.m;
            if count >= per {
                out.push(start..i + 1);
                (start, count) = (i + 1, 0);
            }
        }
        if start < self.groups.len() {
            out.push(start..self.groups.len());
        }
        out
    }

    /// Runs `work(range, buffer)` on every chunk of groups, the first into `out` and the others
    /// on their own threads into zeroed buffers of `out`'s length, which are then added to
    /// `out`.
    fn over_chunks<F>(&self, chunks: &[Range<usize>], out: &mut [f64], work: F)
    where
        F: Fn(Range<usize>, &mut [f64]) + Sync,
    {
        let Some((first, rest)) = chunks.split_first() else {
            return;
        };
        let n = out.len();
        let work = &work;
        std::thread::scope(|s| {
            let handles: Vec<_> = rest
                .iter()
                .map(|r| {
                    let r = r.clone();
                    (
                        r.clone(),
                        s.spawn(move || {
                            let mut buf = vec![0.0; n];
                            work(r, &mut buf);
                            buf
                        }),
                    )
                })
                .collect();
            work(first.clone(), out);
            for (r, h) in handles {
                match h.join() {
                    Ok(buf) => {
                        for (o, b) in out.iter_mut().zip(&buf) {
                            *o += b;
                        }
                    }
                    // A worker that could not finish: do its share here.
                    Err(_) => work(r, out),
                }
            }
        });
    }

    /// `out = H x`.
    pub(super) fn apply(&self, chunks: &[Range<usize>], x: &[f64], out: &mut [f64]) {
        for (o, v) in out.iter_mut().zip(x) {
            *o = v * self.prior;
        }
        self.over_chunks(chunks, out, |r, buf| {
            let mut z = Vec::new();
            self.apply_groups(r, x, buf, &mut z);
        });
    }

    /// The block-Jacobi preconditioner over the exposures: for each weight index, the
    /// exposures-square block of `H` (the robots tie a bump's weights of different exposures
    /// together through their known moves, which is what a plain diagonal misses), inverted.
    fn block_jacobi(&self, chunks: &[Range<usize>]) -> Vec<f64> {
        let ne = self.exposures;
        let nb = ne * ne;
        let mut blocks = vec![0.0; self.j * nb];
        self.over_chunks(chunks, &mut blocks, |r, buf| {
            for g in &self.groups[r] {
                let terms = &self.terms[g.first..g.first + g.m];
                let q = &self.qs[g.q..g.q + g.m * g.m];
                for (o, a) in terms.iter().enumerate() {
                    for (p, b) in terms.iter().enumerate() {
                        let w = q[o * g.m + p];
                        let cell = a.exposure * ne + b.exposure;
                        self.add_products(self.taps_of(a), self.taps_of(b), w, cell, nb, buf);
                    }
                }
            }
        });
        for b in 0..self.j {
            for k in 0..ne {
                blocks[b * nb + k * ne + k] += self.prior;
            }
        }
        blocks
            .chunks(nb)
            .flat_map(|b| super::track::invert(b.to_vec(), ne))
            .collect()
    }

    /// Adds `w * a.x * b.x` (and `w * a.y * b.y`) to `cell` of the block of every weight both
    /// tap lists (sorted by index) share.
    fn add_products(
        &self,
        a: &[Tap],
        b: &[Tap],
        w: f64,
        cell: usize,
        nb: usize,
        blocks: &mut [f64],
    ) {
        let ys = self.y_shift as usize;
        let mut ib = 0;
        for ta in a {
            while ib < b.len() && b[ib].index < ta.index {
                ib += 1;
            }
            let Some(tb) = b.get(ib).filter(|tb| tb.index == ta.index) else {
                continue;
            };
            let i = ta.index as usize;
            let px = w * f64::from(ta.x) * f64::from(tb.x);
            let py = w * f64::from(ta.y) * f64::from(tb.y);
            if let Some(v) = blocks.get_mut(i * nb + cell) {
                *v += px;
            }
            if let Some(v) = blocks.get_mut((i + ys) * nb + cell) {
                *v += py;
            }
        }
    }

    /// Solves `H w = rhs` from the starting point in `w` to `tolerance` (relative residual);
    /// returns the iterations used.
    pub(super) fn solve(&self, w: &mut [f64], tolerance: f64, max_iterations: usize) -> usize {
        let chunks = self.chunks();
        let inv = self.block_jacobi(&chunks);
        let (j, ne) = (self.j, self.exposures);
        let precondition = |r: &[f64], z: &mut [f64]| {
            for b in 0..j {
                let inv = &inv[b * ne * ne..(b + 1) * ne * ne];
                for k in 0..ne {
                    z[k * j + b] = (0..ne).map(|l| inv[k * ne + l] * r[l * j + b]).sum();
                }
            }
        };
        let mut apply = |x: &[f64], out: &mut [f64]| self.apply(&chunks, x, out);
        conjugate_gradients(
            &mut apply,
            &precondition,
            &self.rhs,
            w,
            tolerance,
            max_iterations,
        )
    }
}
