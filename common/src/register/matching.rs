//! Mutual nearest-neighbour matching with a distance limit and a ratio test, for any
//! descriptor distance (Hamming for the classical keypoints, Euclidean for the learned ones).

/// Best and second-best of `dist(j)` over `0..n`: (index, distance, second distance).
fn best_two(n: usize, dist: impl Fn(usize) -> f32) -> Option<(usize, f32, f32)> {
    let mut best: Option<(usize, f32)> = None;
    let mut second = f32::INFINITY;
    for j in 0..n {
        let h = dist(j);
        match best {
            Some((_, b)) if h >= b => second = second.min(h),
            _ => {
                if let Some((_, b)) = best {
                    second = second.min(b);
                }
                best = Some((j, h));
            }
        }
    }
    best.map(|(j, h)| (j, h, second))
}

/// Pairs `(i, j)` of `na` and `nb` items that are each other's nearest under `dist(i, j)`,
/// at most `max` apart, and closer than `ratio` times the second-nearest.
pub fn mutual_matches(
    na: usize,
    nb: usize,
    dist: impl Fn(usize, usize) -> f32,
    max: f32,
    ratio: f32,
) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for i in 0..na {
        let Some((j, h, second)) = best_two(nb, |j| dist(i, j)) else { continue };
        if h > max || (second.is_finite() && h > ratio * second) {
            continue;
        }
        if best_two(na, |k| dist(k, j)).is_some_and(|(back, _, _)| back == i) {
            out.push((i, j));
        }
    }
    out
}
