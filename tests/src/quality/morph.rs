//! Binary morphology on whole-scene masks: square (Chebyshev) dilation and erosion by a
//! radius in pixels, separable, linear in the image size whatever the radius.

/// `out[i] = any(mask in the (2r+1)-square around i)`; outside the image counts as unset.
pub fn dilate(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return mask.to_vec();
    }
    let rows = pass(mask, w, h, r, true, |m, i| m[i]);
    pass(&rows, w, h, r, false, |m, i| m[i])
}

/// `out[i] = all(mask in the (2r+1)-square around i)`; outside the image counts as unset,
/// so a region touching the border is eroded from it too.
pub fn erode(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    if r == 0 {
        return mask.to_vec();
    }
    let inv: Vec<bool> = mask.iter().map(|&v| !v).collect();
    // Pad semantics: erosion = not(dilation of the complement, with the outside set).
    let rows = pass_outside_set(&inv, w, h, r, true);
    let d = pass_outside_set(&rows, w, h, r, false);
    d.iter().map(|&v| !v).collect()
}

/// One 1-D pass (along rows when `along_x`) of a running count; outside is unset.
fn pass(
    m: &[bool],
    w: usize,
    h: usize,
    r: usize,
    along_x: bool,
    get: impl Fn(&[bool], usize) -> bool,
) -> Vec<bool> {
    let mut out = vec![false; w * h];
    let (n, lines) = if along_x { (w, h) } else { (h, w) };
    let idx = |line: usize, k: usize| if along_x { line * w + k } else { k * w + line };
    for line in 0..lines {
        let mut count = 0usize;
        // Window [k − r, k + r]: prime with [0, r).
        for k in 0..r.min(n) {
            count += get(m, idx(line, k)) as usize;
        }
        for k in 0..n {
            if k + r < n {
                count += get(m, idx(line, k + r)) as usize;
            }
            if k > r {
                count -= get(m, idx(line, k - r - 1)) as usize;
            }
            out[idx(line, k)] = count > 0;
        }
    }
    out
}

/// As [`pass`], with everything outside the image set.
fn pass_outside_set(m: &[bool], w: usize, h: usize, r: usize, along_x: bool) -> Vec<bool> {
    let mut out = pass(m, w, h, r, along_x, |m, i| m[i]);
    let (n, lines) = if along_x { (w, h) } else { (h, w) };
    for line in 0..lines {
        for k in 0..n.min(r) {
            let i = if along_x { line * w + k } else { k * w + line };
            out[i] = true;
            let k2 = n - 1 - k;
            let j = if along_x {
                line * w + k2
            } else {
                k2 * w + line
            };
            out[j] = true;
        }
    }
    out
}

/// Marks every pixel within Euclidean distance `r` (pixels) of a set pixel.
pub fn dilate_disc(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    let ri = r as isize;
    let offs: Vec<(isize, isize)> = (-ri..=ri)
        .flat_map(|dy| (-ri..=ri).map(move |dx| (dx, dy)))
        .filter(|(dx, dy)| dx * dx + dy * dy <= ri * ri)
        .collect();
    // The discs of the border pixels cover those of the interior ones.
    let mut out = mask.to_vec();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !mask[i] {
                continue;
            }
            let interior = x > 0
                && y > 0
                && x + 1 < w
                && y + 1 < h
                && mask[i - 1]
                && mask[i + 1]
                && mask[i - w]
                && mask[i + w];
            if interior {
                continue;
            }
            for &(dx, dy) in &offs {
                let (nx, ny) = (x as isize + dx, y as isize + dy);
                if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                    out[ny as usize * w + nx as usize] = true;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_dilation_and_erosion() {
        let (w, h) = (9, 7);
        let mut m = vec![false; w * h];
        m[3 * w + 4] = true;
        let d = dilate(&m, w, h, 2);
        assert_eq!(d.iter().filter(|&&v| v).count(), 25);
        assert!(d[w + 2] && d[5 * w + 6] && !d[w + 1]);
        let e = erode(&d, w, h, 2);
        assert_eq!(e, m);
        let e1 = erode(&d, w, h, 1);
        assert_eq!(e1.iter().filter(|&&v| v).count(), 9);
        // The border erodes a region touching it.
        let full = vec![true; w * h];
        let ef = erode(&full, w, h, 1);
        assert_eq!(ef.iter().filter(|&&v| v).count(), (w - 2) * (h - 2));
    }

    #[test]
    fn disc_dilation() {
        let (w, h) = (9, 9);
        let mut m = vec![false; w * h];
        m[4 * w + 4] = true;
        let d = dilate_disc(&m, w, h, 2);
        assert_eq!(d.iter().filter(|&&v| v).count(), 13);
    }
}
