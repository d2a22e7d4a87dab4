//! Mutual nearest-neighbour matching with a distance limit and a ratio test, for any
//! descriptor distance (Hamming for the classical keypoints, Euclidean for the learned ones).

/// Pairs `(i, j)` of `na` and `nb` items that are each other's nearest under `dist(i, j)`,
/// at most `max` apart, and closer than `ratio` times the second-nearest.
///
/// Each distance is computed once: the `na x nb` table gives both the row minima (with the
/// second-nearest for the ratio test) and the column minima (for the mutual check).
pub fn mutual_matches(
    na: usize,
    nb: usize,
    dist: impl Fn(usize, usize) -> f32,
    max: f32,
    ratio: f32,
) -> Vec<(usize, usize)> {
    if na == 0 || nb == 0 {
        return Vec::new();
    }
    // Nearest of each column: (row, distance); ties go to the first row.
    let mut column_best = vec![(usize::MAX, f32::INFINITY); nb];
    // Nearest and second-nearest of each row: (column, distance, second distance).
    let mut row_best = Vec::with_capacity(na);
    let mut row = vec![0.0f32; nb];
    for i in 0..na {
        row.iter_mut().enumerate().for_each(|(j, d)| *d = dist(i, j));
        let (mut best, mut first, mut second) = (0, f32::INFINITY, f32::INFINITY);
        for (j, &d) in row.iter().enumerate() {
            if d < first {
                (best, second, first) = (j, first, d);
            } else if d < second {
                second = d;
            }
            if d < column_best[j].1 {
                column_best[j] = (i, d);
            }
        }
        row_best.push((best, first, second));
    }
    row_best
        .into_iter()
        .enumerate()
        .filter(|&(i, (j, h, second))| {
            h <= max && (!second.is_finite() || h <= ratio * second) && column_best[j].0 == i
        })
        .map(|(i, (j, _, _))| (i, j))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only pairs that are each other's nearest are kept, and a row whose two nearest are
    /// about equally near fails the ratio test.
    #[test]
    fn keeps_mutual_nearest_and_applies_the_ratio_test() {
        // Items on a line; distance = |position difference|.
        let a = [0.0f32, 10.0, 20.0, 30.0];
        let b = [0.5f32, 10.2, 25.0, 31.0];
        let d = |i: usize, j: usize| (a[i] - b[j]).abs();
        // a2 (20) and a3 (30) are both 5 from b2 (25): the first row wins the tie, so a2 -> b2
        // is mutual; a3's own nearest is b3 (1 away).
        assert_eq!(mutual_matches(4, 4, d, 100.0, 0.9), vec![(0, 0), (1, 1), (2, 2), (3, 3)]);
        // A distance limit of 2 drops a2 -> b2.
        assert_eq!(mutual_matches(4, 4, d, 2.0, 0.9), vec![(0, 0), (1, 1), (3, 3)]);
        // b with two items near a0: neither passes a ratio of 0.5.
        let b2 = [0.4f32, -0.5, 30.0];
        let d2 = |i: usize, j: usize| (a[i] - b2[j]).abs();
        assert_eq!(mutual_matches(4, 3, d2, 100.0, 0.5), vec![(3, 2)]);
        // Not mutual: a0 and a1 both nearest to the single b item; only a0 (nearer) keeps it.
        let d3 = |i: usize, _j: usize| [1.0f32, 2.0, 50.0, 60.0][i];
        assert_eq!(mutual_matches(4, 1, d3, 100.0, 0.9), vec![(0, 0)]);
        assert!(mutual_matches(0, 3, d, 100.0, 0.9).is_empty());
    }
}
