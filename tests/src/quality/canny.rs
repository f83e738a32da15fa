//! OpenCV's edge detector, bit for bit: `Canny(GaussianBlur(gray, (3, 3), 0), 40, 100)` on
//! `cvtColor(rgb, RGB2GRAY)`, the definition of the edge F1 in
//! `shared/notes/quality-metrics.md`.
//!
//! Written in Rust so `report` and the tests need no Python; `tests/tests/it/quality.rs`
//! checks it against cv2 on generated images. What OpenCV 4 does, step by step:
//! - gray: `(4899·R + 9617·G + 1868·B + 2¹³) >> 14` (its fixed-point RGB2GRAY);
//! - blur: the 3×3 kernel `[1 2 1]ᵀ[1 2 1]/16`, computed exactly in fixed point and rounded
//!   half up, `BORDER_REFLECT_101`;
//! - Sobel 3×3 in 16-bit integers with `BORDER_REPLICATE`, magnitude `|dx| + |dy|` (L1, the
//!   default `L2gradient=false`);
//! - non-maximum suppression in three directions with OpenCV's tan 22.5° test and its
//!   asymmetric `>`/`>=` comparisons, the magnitude zero outside the image;
//! - hysteresis: pixels above `high` seed, 8-connected pixels above `low` that survived the
//!   suppression join them.

/// A gray 8-bit image, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Gray {
    pub w: usize,
    pub h: usize,
    pub data: Vec<u8>,
}

/// OpenCV's RGB2GRAY of 8-bit pixels.
#[inline]
pub fn cv_gray(p: [u8; 3]) -> u8 {
    ((4899 * p[0] as u32 + 9617 * p[1] as u32 + 1868 * p[2] as u32 + (1 << 13)) >> 14) as u8
}

#[inline]
fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let mut i = i;
    if i < 0 {
        i = -i;
    }
    if i >= n {
        i = 2 * n - 2 - i;
    }
    i as usize
}

/// `GaussianBlur(src, (3, 3), 0)` of an 8-bit image.
pub fn gaussian3(src: &Gray) -> Gray {
    let (w, h) = (src.w, src.h);
    let mut tmp = vec![0u16; w * h];
    for y in 0..h {
        let row = &src.data[y * w..(y + 1) * w];
        for x in 0..w {
            let l = row[reflect101(x as isize - 1, w)] as u16;
            let r = row[reflect101(x as isize + 1, w)] as u16;
            tmp[y * w + x] = l + 2 * row[x] as u16 + r;
        }
    }
    let mut data = vec![0u8; w * h];
    for y in 0..h {
        let (u, d) = (reflect101(y as isize - 1, h), reflect101(y as isize + 1, h));
        for x in 0..w {
            let s = tmp[u * w + x] as u32 + 2 * tmp[y * w + x] as u32 + tmp[d * w + x] as u32;
            data[y * w + x] = ((s + 8) >> 4) as u8;
        }
    }
    Gray { w, h, data }
}

/// `Canny(src, low, high)` (aperture 3, L1 gradient): 1 on edges, 0 elsewhere.
pub fn canny(src: &Gray, low: f64, high: f64) -> Vec<u8> {
    let (w, h) = (src.w, src.h);
    let (mut low, mut high) = (low, high);
    if low > high {
        std::mem::swap(&mut low, &mut high);
    }
    let (low, high) = (low.floor() as i32, high.floor() as i32);
    if w == 0 || h == 0 {
        return vec![];
    }
    let px = |x: isize, y: isize| -> i32 {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        src.data[y * w + x] as i32
    };
    let mut dx = vec![0i32; w * h];
    let mut dy = vec![0i32; w * h];
    // Magnitudes with a zero border of one pixel all round: (w + 2) × (h + 2).
    let mw = w + 2;
    let mut mag = vec![0i32; mw * (h + 2)];
    for y in 0..h as isize {
        for x in 0..w as isize {
            let gx = px(x + 1, y - 1) + 2 * px(x + 1, y) + px(x + 1, y + 1)
                - px(x - 1, y - 1)
                - 2 * px(x - 1, y)
                - px(x - 1, y + 1);
            let gy = px(x - 1, y + 1) + 2 * px(x, y + 1) + px(x + 1, y + 1)
                - px(x - 1, y - 1)
                - 2 * px(x, y - 1)
                - px(x + 1, y - 1);
            let i = y as usize * w + x as usize;
            dx[i] = gx;
            dy[i] = gy;
            mag[(y as usize + 1) * mw + x as usize + 1] = gx.abs() + gy.abs();
        }
    }
    const SHIFT: i64 = 15;
    let tg22 = (0.414_213_562_373_095_f64 * (1i64 << SHIFT) as f64 + 0.5) as i64;
    // 0: candidate (survived suppression, above low); 1: not an edge; 2: edge.
    let mut map = vec![1u8; w * h];
    let mut stack = vec![];
    for y in 0..h {
        for x in 0..w {
            let j = (y + 1) * mw + x + 1;
            let m = mag[j];
            if m <= low {
                continue;
            }
            let (xs, ys) = (dx[y * w + x] as i64, dy[y * w + x] as i64);
            let ax = xs.abs();
            let ay = ys.abs() << SHIFT;
            let tg22x = ax * tg22;
            let keep = if ay < tg22x {
                m > mag[j - 1] && m >= mag[j + 1]
            } else {
                let tg67x = tg22x + (ax << (SHIFT + 1));
                if ay > tg67x {
                    m > mag[j - mw] && m >= mag[j + mw]
                } else {
                    let s: isize = if (xs ^ ys) < 0 { -1 } else { 1 };
                    m > mag[(j as isize - mw as isize - s) as usize]
                        && m > mag[(j as isize + mw as isize + s) as usize]
                }
            };
            if !keep {
                continue;
            }
            if m > high {
                map[y * w + x] = 2;
                stack.push(y * w + x);
            } else {
                map[y * w + x] = 0;
            }
        }
    }
    while let Some(i) = stack.pop() {
        let (x, y) = ((i % w) as isize, (i / w) as isize);
        for ny in y - 1..=y + 1 {
            for nx in x - 1..=x + 1 {
                if nx < 0 || ny < 0 || nx >= w as isize || ny >= h as isize {
                    continue;
                }
                let k = ny as usize * w + nx as usize;
                if map[k] == 0 {
                    map[k] = 2;
                    stack.push(k);
                }
            }
        }
    }
    map.iter().map(|&v| (v == 2) as u8).collect()
}

/// The edges the quality figures use: `Canny(GaussianBlur(gray, 3×3), 40, 100)`.
pub fn edges(gray: &Gray) -> Vec<u8> {
    canny(&gaussian3(gray), 40.0, 100.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_step_gives_one_straight_edge() {
        let (w, h) = (32, 16);
        let data = (0..w * h)
            .map(|i| if i % w < 16 { 20 } else { 200 })
            .collect();
        let e = edges(&Gray { w, h, data });
        for y in 0..h {
            let cols: Vec<usize> = (0..w).filter(|&x| e[y * w + x] == 1).collect();
            assert_eq!(cols.len(), 1, "row {y}: {cols:?}");
            assert!(cols[0] == 15 || cols[0] == 16, "row {y}: {cols:?}");
        }
        let flat = Gray {
            w,
            h,
            data: vec![90; w * h],
        };
        assert!(edges(&flat).iter().all(|&v| v == 0));
    }

    #[test]
    fn blur_rounds_half_up_and_reflects() {
        let g = Gray {
            w: 3,
            h: 1,
            data: vec![0, 1, 0],
        };
        // Row: reflect-101 gives [1,0,1 | 0,1,0 | 1,0,1] horizontally; vertically the
        // single row reflects onto itself: 4·(0+2+0)=8 → (8+8)>>4 = 1 in the middle.
        let b = gaussian3(&g);
        assert_eq!(b.data, vec![1, 1, 1]);
    }
}
