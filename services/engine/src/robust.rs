//! A robust starting point for outlier gating: the rotation that most frames agree with,
//! found by consensus over contiguous time blocks.
//!
//! Least squares followed by a residual gate breaks down when wrong frames are many and
//! agree with each other: a tracker that follows a decoy for seconds at a time gives a
//! second cluster of frames, consistent within each stretch, that pulls the least-squares
//! solution between the two and inflates the residuals' scale until nothing is rejected
//! (docs/ESTIMATOR.md, "Decoys", has the figures of a plain least-squares solve against
//! the share of decoy frames).
//!
//! A decoy at a fixed place near the target is consistent with one rotation only while the
//! geometry stays put: its offset from the target is seen from a changing range and
//! direction, so stretches far apart in time imply different rotations, whereas the true
//! target's frames agree with the true mount throughout. The largest set of frames that
//! one rotation explains (maximum consensus, as in RANSAC and the truncated-least-squares
//! estimators GNC-TLS and TEASER++) is therefore the true target's even when the decoy has
//! more frames in total, as long as no single rotation explains more decoy than true
//! frames.
//!
//! The search is exhaustive and deterministic over block pairs: frames are grouped into at
//! most [`MAX_BLOCKS`] contiguous blocks, each summarised by its weighted mean measured and
//! reference directions; every pair of blocks whose directions are at least
//! [`MIN_PAIR_SEPARATION_RAD`] apart fixes a rotation (and every single block one, nearest
//! the prior, for geometry that barely changes); each hypothesis is scored by the frames of
//! the blocks it explains. Cost: O(blocks³), ~31 000 block residuals for 40 blocks.

use nalgebra::{Rotation3, Unit, Vector3};

use crate::frames::Frames;
use crate::observation::Observation;
use crate::wahba::WahbaAccumulator;

/// Most blocks the frames are grouped into.
pub const MAX_BLOCKS: usize = 40;
/// Fewest frames per block.
const MIN_BLOCK_FRAMES: usize = 5;
/// Two blocks fix a rotation when their reference directions are at least this far apart.
pub const MIN_PAIR_SEPARATION_RAD: f64 = 0.05;
/// A block agrees with a hypothesis when its mean directions do to within this many of its
/// frames' own σ (the weights', which count the GNSS error seen from the block's range)…
const BLOCK_GATE_SIGMA: f64 = 5.0;
/// …or within this angle, radians (0.1°: correlated GNSS error and the hypothesis' own
/// error from two blocks' noise).
const BLOCK_GATE_FLOOR_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;

struct Block {
    p: Vector3<f64>,
    l: Vector3<f64>,
    frames: usize,
    gate_rad: f64,
    range: std::ops::Range<usize>,
}

fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// The blocks of the `n` frames of `frames` that `pool` selects (by their index among
/// those), in one pass.
fn blocks<F: Frames + ?Sized>(frames: &F, pool: &[bool], n: usize) -> Result<Vec<Block>, F::Error> {
    let count = MAX_BLOCKS.min(n / MIN_BLOCK_FRAMES);
    let range = |b: usize| (b * n / count)..((b + 1) * n / count);
    let mut sums = vec![(Vector3::zeros(), Vector3::zeros(), 0.0); count];
    if count > 0 {
        let (mut b, mut end, mut i) = (0usize, range(0).end, 0usize);
        frames.for_each(|j, o, _| {
            if !pool[j] {
                return;
            }
            while i >= end && b + 1 < count {
                b += 1;
                end = range(b).end;
            }
            let (p, l, w) = &mut sums[b];
            *p += o.p_pod * o.weight;
            *l += o.l_body * o.weight;
            *w += o.weight;
            i += 1;
        })?;
    }
    let mut out = Vec::with_capacity(count);
    for (b, (p, l, w)) in sums.into_iter().enumerate() {
        let range = range(b);
        let frames = range.len();
        if !(w > 0.0 && w.is_finite()) || p.norm() == 0.0 || l.norm() == 0.0 {
            continue;
        }
        // The frames' own σ at the block's mean weight.
        let sigma = (frames as f64 / w).sqrt();
        out.push(Block {
            p: p.normalize(),
            l: l.normalize(),
            frames,
            gate_rad: (BLOCK_GATE_SIGMA * sigma).max(BLOCK_GATE_FLOOR_RAD),
            range,
        });
    }
    Ok(out)
}

/// The rotation taking `l` onto `p` that is nearest `prior` (the prior, then the shortest
/// arc from `prior·l` to `p`).
fn nearest_to_prior(p: &Vector3<f64>, l: &Vector3<f64>, prior: &Rotation3<f64>) -> Rotation3<f64> {
    let from = prior * l;
    let axis = from.cross(p);
    match Unit::try_new(axis, 1e-15) {
        Some(axis) => Rotation3::from_axis_angle(&axis, angle(&from, p)) * prior,
        None => *prior,
    }
}

/// The consensus of `observations` (in time order): for each frame, whether it belongs to
/// a block the best-supported rotation explains, and that rotation. `None` when there are
/// too few frames to form blocks.
pub fn consensus(
    observations: &[Observation],
    prior: &Rotation3<f64>,
) -> Option<(Rotation3<f64>, Vec<bool>)> {
    let all = vec![true; observations.len()];
    let Ok(found) = consensus_of(observations, &all, observations.len(), prior);
    found
}

/// The best-supported rotation and, for each frame, whether it belongs to a block the
/// rotation explains.
pub(crate) type Consensus = (Rotation3<f64>, Vec<bool>);

/// [`consensus`] of the `n` frames of `frames` that `pool` selects, in one pass over them;
/// the membership is over all of `frames` (false outside the pool).
pub(crate) fn consensus_of<F: Frames + ?Sized>(
    frames: &F,
    pool: &[bool],
    n: usize,
    prior: &Rotation3<f64>,
) -> Result<Option<Consensus>, F::Error> {
    let blocks = blocks(frames, pool, n)?;
    if blocks.len() < 2 {
        return Ok(None);
    }
    let score = |r: &Rotation3<f64>| -> usize {
        blocks
            .iter()
            .filter(|b| angle(&(r * b.l), &b.p) <= b.gate_rad)
            .map(|b| b.frames)
            .sum()
    };
    let mut best: Option<(usize, f64, Rotation3<f64>)> = None;
    let mut consider = |r: Rotation3<f64>, separation: f64| {
        let s = score(&r);
        let better = match &best {
            None => true,
            Some((bs, bsep, _)) => s > *bs || (s == *bs && separation > *bsep),
        };
        if better {
            best = Some((s, separation, r));
        }
    };
    for b in &blocks {
        consider(nearest_to_prior(&b.p, &b.l, prior), 0.0);
    }
    for (i, a) in blocks.iter().enumerate() {
        for b in &blocks[i + 1..] {
            let separation = angle(&a.l, &b.l);
            // A rotation keeps angles: a pair whose measured directions are not as far
            // apart as their reference ones has a wrong block in it.
            if separation < MIN_PAIR_SEPARATION_RAD
                || (angle(&a.p, &b.p) - separation).abs() > a.gate_rad + b.gate_rad
            {
                continue;
            }
            let mut acc = WahbaAccumulator::default();
            acc.add_pair(&a.p, &a.l, 1.0);
            acc.add_pair(&b.p, &b.l, 1.0);
            consider(acc.best_fit(), separation);
        }
    }
    let Some((_, _, rotation)) = best else {
        return Ok(None);
    };
    // Membership by index among the pool's frames, then over all frames.
    let mut in_pool = vec![false; n];
    for b in &blocks {
        if angle(&(rotation * b.l), &b.p) <= b.gate_rad {
            for m in &mut in_pool[b.range.clone()] {
                *m = true;
            }
        }
    }
    let mut in_pool = in_pool.into_iter();
    let members = pool
        .iter()
        .map(|p| *p && in_pool.next().unwrap_or(false))
        .collect();
    Ok(Some((rotation, members)))
}
