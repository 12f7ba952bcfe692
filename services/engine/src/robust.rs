//! A robust starting point for outlier gating: the rotation that the widest geometry of
//! frames agrees with, found by consensus over target-consistent pieces of time blocks.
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
//! target's frames agree with the true mount throughout. What tells them apart is the
//! geometry a rotation explains, not the number of frames: a decoy followed on nine frames
//! in ten gives one rotation more frames than the target's, but all from the narrow span of
//! lines of sight over which its offset stays put, whereas the target's few frames come
//! from the whole flight. Frames from one geometry are one piece of evidence repeated.
//!
//! The units are *pieces*: frames are grouped into at most [`MAX_BLOCKS`] contiguous time
//! blocks, and each block is cut where the tracker changes lock (the angle between
//! consecutive lines of sight of one target in the pod frame, or the distance of the newer
//! from the great circle through the two before, jumps away from the same in the body
//! frame: a rotation keeps both, a switch of object does not), so that a piece holds one
//! object's frames, summarised by their weighted mean measured and reference directions.
//! The pieces of one *segment* (a run of one target's frames
//! between changes of lock) share a weight of 1: a lock held for long is one piece of
//! evidence seen from the geometry it spans. Every pair of pieces whose directions are at
//! least [`MIN_PAIR_SEPARATION_RAD`] apart fixes a rotation (and every single piece one,
//! nearest the prior, for geometry that barely changes). Each hypothesis is scored by the
//! spread of the lines of sight of the *other* pieces it explains: the smallest eigenvalue
//! of `Σ wₖ (I − lₖ lₖᵀ)` (the information about the weakest axis), plus a floor per
//! unit of weight so that where the geometry barely changes the number of segments
//! decides; `wₖ` is the piece's share of its segment times `1 − (residual / gate)²`, so
//! that a piece explained only to the edge of its gate (a decoy that one rotation follows
//! over a stretch of geometry) counts for little beside one explained to within its
//! noise. The pieces that fixed a hypothesis do not count towards it (two pieces always
//! agree with their own rotation); ties go to the frames explained. Cost: O(pieces³):
//! ~31 000 piece residuals for 40 pieces, ~10⁵ when the lock changes every few seconds
//! (at most [`MAX_BLOCKS`] × 4 pieces).

use nalgebra::{Matrix3, Rotation3, SymmetricEigen, Unit, Vector3};

use crate::frames::Frames;
use crate::observation::Observation;
use crate::wahba::WahbaAccumulator;

/// Most blocks the frames are grouped into.
pub const MAX_BLOCKS: usize = 40;
/// Fewest frames per block, and per piece that takes part in the consensus.
const MIN_BLOCK_FRAMES: usize = 5;
/// Most pieces a block is cut into; a tracker that changes lock more often than this within
/// a block has its later frames in the block's last piece (the consensus degrades to the
/// mixed blocks of a flickering lock rather than growing without bound).
const MAX_PIECES_PER_BLOCK: usize = 4;
/// A change of lock: consecutive frames of one target whose pod-frame angle differs from
/// their body-frame angle by more than this many of the pair's σ…
const SWITCH_SIGMA: f64 = 5.0;
/// …and by more than this angle, radians (the piece gate's floor: a smaller jump is within
/// what a piece's gate tolerates anyway).
const SWITCH_FLOOR_RAD: f64 = BLOCK_GATE_FLOOR_RAD;
/// Two pieces fix a rotation when their reference directions are at least this far apart.
pub const MIN_PAIR_SEPARATION_RAD: f64 = 0.05;
/// A piece agrees with a hypothesis when its mean directions do to within this many of its
/// frames' own σ (the weights', which count the GNSS error seen from the piece's range)…
const BLOCK_GATE_SIGMA: f64 = 5.0;
/// …or within this angle, radians (0.1°: correlated GNSS error and the hypothesis' own
/// error from two pieces' noise).
const BLOCK_GATE_FLOOR_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;
/// Each unit of explained weight adds this spread, radians, squared, to a hypothesis'
/// score: where the lines of sight barely change (a hover, a distant target) the number of
/// segments decides, and a spread of lines of sight this wide is worth one more segment.
const SPREAD_FLOOR_RAD: f64 = 0.1;

/// Frames of one object within one time block, summarised.
struct Piece {
    p: Vector3<f64>,
    l: Vector3<f64>,
    frames: usize,
    gate_rad: f64,
    /// The segment (a run of one target's frames between changes of lock) it belongs to.
    segment: usize,
}

fn angle(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.cross(b).norm().atan2(a.dot(b))
}

/// A segment being followed: the target its frames track, its piece in the current block
/// (if any), and its latest frame.
struct Open {
    target: u32,
    segment: usize,
    piece: Option<usize>,
    p: Vector3<f64>,
    l: Vector3<f64>,
    sigma2: f64,
    /// The frame of the segment before the latest, if any: `p`, `l`.
    before: Option<(Vector3<f64>, Vector3<f64>)>,
}

/// Whether the tracker changed lock between `x`'s latest frame and (`p`, `l`) of variance
/// `sigma2`: a rotation keeps the angle to the latest frame (a jump along the motion) and
/// the signed distance from the great circle through the two latest frames (a jump across
/// it, which barely changes that angle when the lines of sight move fast). NaN (a
/// non-finite frame) is no evidence of a switch.
fn switched(x: &Open, p: &Vector3<f64>, l: &Vector3<f64>, sigma2: f64) -> bool {
    let sigma = (x.sigma2 + sigma2).sqrt();
    let along = (angle(&x.p, p) - angle(&x.l, l)).abs();
    if along > (SWITCH_SIGMA * sigma).max(SWITCH_FLOOR_RAD) {
        return true;
    }
    let Some((p0, l0)) = &x.before else {
        return false;
    };
    let (np, nl) = (p0.cross(&x.p), l0.cross(&x.l));
    // Two frames closer than the noise fix no circle.
    if !(np.norm() > SWITCH_SIGMA * sigma && nl.norm() > SWITCH_SIGMA * sigma) {
        return false;
    }
    let across = (np.dot(p) / np.norm() - nl.dot(l) / nl.norm()).abs();
    // The distance from a circle through two noisy frames, one step on: √6 of a frame's σ.
    across > (SWITCH_SIGMA * 6f64.sqrt() * sigma).max(SWITCH_FLOOR_RAD)
}

/// Sums of a piece's frames.
#[derive(Default)]
struct Sums {
    p: Vector3<f64>,
    l: Vector3<f64>,
    w: f64,
    frames: usize,
    segment: usize,
}

/// The pieces by index (`None`: too few frames to take part) and each pooled frame's piece
/// (by its index among the pooled frames).
type Pieces = (Vec<Option<Piece>>, Vec<u32>);

/// The pieces of the `n` frames of `frames` that `pool` selects (by their index among
/// those), in one pass, and each pooled frame's piece.
fn pieces<F: Frames + ?Sized>(frames: &F, pool: &[bool], n: usize) -> Result<Pieces, F::Error> {
    let count = MAX_BLOCKS.min(n / MIN_BLOCK_FRAMES);
    let range = |b: usize| (b * n / count)..((b + 1) * n / count);
    let mut sums: Vec<Sums> = Vec::new();
    let mut piece_of = vec![0u32; if count > 0 { n } else { 0 }];
    if count > 0 {
        let (mut b, mut end, mut i) = (0usize, range(0).end, 0usize);
        // The segment followed for each target, and how many pieces the block has.
        let mut open: Vec<Open> = Vec::new();
        let mut segments = 0usize;
        let mut in_block = 0usize;
        frames.for_each(|j, o, t| {
            if !pool[j] {
                return;
            }
            while i >= end && b + 1 < count {
                b += 1;
                end = range(b).end;
                for x in &mut open {
                    x.piece = None;
                }
                in_block = 0;
            }
            let sigma2 = if o.weight > 0.0 {
                1.0 / o.weight
            } else {
                f64::INFINITY
            };
            let slot = open.iter().position(|x| x.target == t);
            let full = in_block >= MAX_PIECES_PER_BLOCK;
            // A change of lock starts a new segment (unless the block is full: its frames
            // then stay with the piece they would have joined).
            let switched =
                !full && slot.is_some_and(|s| switched(&open[s], &o.p_pod, &o.l_body, sigma2));
            let segment = match slot {
                Some(s) if !switched => open[s].segment,
                _ => {
                    segments += 1;
                    segments - 1
                }
            };
            let current = slot.and_then(|s| open[s].piece).filter(|_| !switched);
            let piece = match current {
                Some(piece) => piece,
                None if full => sums.len() - 1,
                None => {
                    sums.push(Sums {
                        segment,
                        ..Sums::default()
                    });
                    in_block += 1;
                    sums.len() - 1
                }
            };
            let before = slot.filter(|_| !switched).map(|s| (open[s].p, open[s].l));
            let latest = Open {
                target: t,
                segment,
                piece: Some(piece),
                p: o.p_pod,
                l: o.l_body,
                sigma2,
                before,
            };
            match slot {
                Some(s) => open[s] = latest,
                None => open.push(latest),
            }
            let s = &mut sums[piece];
            s.p += o.p_pod * o.weight;
            s.l += o.l_body * o.weight;
            s.w += o.weight;
            s.frames += 1;
            if let Some(at) = piece_of.get_mut(i) {
                *at = piece as u32;
            }
            i += 1;
        })?;
    }
    let out = sums
        .into_iter()
        .map(|s| {
            if s.frames < MIN_BLOCK_FRAMES
                || !(s.w > 0.0 && s.w.is_finite())
                || s.p.norm() == 0.0
                || s.l.norm() == 0.0
            {
                return None;
            }
            // The frames' own σ at the piece's mean weight.
            let sigma = (s.frames as f64 / s.w).sqrt();
            Some(Piece {
                p: s.p.normalize(),
                l: s.l.normalize(),
                frames: s.frames,
                gate_rad: (BLOCK_GATE_SIGMA * sigma).max(BLOCK_GATE_FLOOR_RAD),
                segment: s.segment,
            })
        })
        .collect();
    Ok((out, piece_of))
}

/// A rotation, its score (geometry, then frames explained) and the separation of the
/// pieces that fixed it.
struct Hypothesis {
    score: (f64, usize),
    separation: f64,
    rotation: Rotation3<f64>,
}

impl Hypothesis {
    fn beats(&self, other: &Self) -> bool {
        let (s, o) = (self.score, other.score);
        s.0 > o.0
            || (s.0 == o.0 && (s.1 > o.1 || (s.1 == o.1 && self.separation > other.separation)))
    }
}

/// The smallest eigenvalue of `m` (symmetric), 0 when it cannot be computed.
fn smallest_eigenvalue(m: &Matrix3<f64>) -> f64 {
    let e = SymmetricEigen::new(*m).eigenvalues;
    let min = e.min();
    if min.is_finite() { min.max(0.0) } else { 0.0 }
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
/// a piece the best-supported rotation explains, and that rotation. `None` when there are
/// too few frames to form two pieces.
pub fn consensus(
    observations: &[Observation],
    prior: &Rotation3<f64>,
) -> Option<(Rotation3<f64>, Vec<bool>)> {
    let all = vec![true; observations.len()];
    let Ok(found) = consensus_of(observations, &all, observations.len(), prior);
    found
}

/// The best-supported rotation and, for each frame, whether it belongs to a piece the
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
    let (all, piece_of) = pieces(frames, pool, n)?;
    let units: Vec<&Piece> = all.iter().flatten().collect();
    if units.len() < 2 {
        return Ok(None);
    }
    // Each segment weighs 1, shared among its pieces: a lock held for long is one piece of
    // evidence seen from the geometry it spans, not one per block.
    let mut per_segment: Vec<usize> = Vec::new();
    for b in &units {
        if per_segment.len() <= b.segment {
            per_segment.resize(b.segment + 1, 0);
        }
        per_segment[b.segment] += 1;
    }
    let weight = |b: &Piece| 1.0 / per_segment[b.segment] as f64;
    let explains = |r: &Rotation3<f64>, b: &Piece| angle(&(r * b.l), &b.p) <= b.gate_rad;
    // The geometry of the pieces the hypothesis explains other than those that fixed it,
    // then the frames of all the pieces it explains. Each piece weighs its share of its
    // segment times `1 − (residual / gate)²`: a piece at the edge of the gate is barely
    // explained (a decoy that one rotation follows over a stretch of geometry fits it only
    // to within the gate; the target, to within its noise).
    let score = |r: &Rotation3<f64>, generators: [usize; 2]| -> (f64, usize) {
        let mut spread = Matrix3::zeros();
        let mut support = 0.0;
        let mut explained = 0usize;
        for (u, b) in units.iter().enumerate() {
            let residual = angle(&(r * b.l), &b.p);
            // NaN explains nothing.
            let inside = residual <= b.gate_rad;
            if !inside {
                continue;
            }
            explained += b.frames;
            if !generators.contains(&u) {
                let w = weight(b) * (1.0 - (residual / b.gate_rad).powi(2));
                spread += (Matrix3::identity() - b.l * b.l.transpose()) * w;
                support += w;
            }
        }
        let geometry = smallest_eigenvalue(&spread) + SPREAD_FLOOR_RAD.powi(2) * support;
        (geometry, explained)
    };
    let mut best: Option<Hypothesis> = None;
    let mut consider = |r: Rotation3<f64>, generators: [usize; 2], separation: f64| {
        let h = Hypothesis {
            score: score(&r, generators),
            separation,
            rotation: r,
        };
        if best.as_ref().is_none_or(|b| h.beats(b)) {
            best = Some(h);
        }
    };
    for (u, b) in units.iter().enumerate() {
        consider(nearest_to_prior(&b.p, &b.l, prior), [u, u], 0.0);
    }
    for (i, a) in units.iter().enumerate() {
        for (j, b) in units.iter().enumerate().skip(i + 1) {
            let separation = angle(&a.l, &b.l);
            // A rotation keeps angles: a pair whose measured directions are not as far
            // apart as their reference ones has a wrong piece in it.
            if separation < MIN_PAIR_SEPARATION_RAD
                || (angle(&a.p, &b.p) - separation).abs() > a.gate_rad + b.gate_rad
            {
                continue;
            }
            let mut acc = WahbaAccumulator::default();
            acc.add_pair(&a.p, &a.l, 1.0);
            acc.add_pair(&b.p, &b.l, 1.0);
            consider(acc.best_fit(), [i, j], separation);
        }
    }
    let Some(Hypothesis { rotation, .. }) = best else {
        return Ok(None);
    };
    // Membership by piece, for the pool's frames by their index among them, then over all
    // frames.
    let explained: Vec<bool> = all
        .iter()
        .map(|p| p.as_ref().is_some_and(|p| explains(&rotation, p)))
        .collect();
    let mut in_pool = piece_of
        .iter()
        .map(|k| explained.get(*k as usize).copied().unwrap_or(false));
    let members = pool
        .iter()
        .map(|p| *p && in_pool.next().unwrap_or(false))
        .collect();
    Ok(Some((rotation, members)))
}
