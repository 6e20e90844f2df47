//! Lattice assembly: grows a 2D grid of feature candidates from a seed by predicting each
//! neighbour from the grid already found (robust to perspective and moderate distortion),
//! then orders it as the target's cols x rows in a right-handed image orientation.

use super::DetectError;
use nalgebra::{Point2, Vector2};
use std::collections::{HashMap, VecDeque};

type Cells = HashMap<(i32, i32), usize>;

/// Saddle phases of checkerboard candidates: grid neighbours must have opposite polarity,
/// i.e. cos(2 (phase_a - phase_b)) < 0.
fn compatible(phase: Option<&[f64]>, a: usize, b: usize) -> bool {
    phase.is_none_or(|ph| (2.0 * (ph[a] - ph[b])).cos() < 0.0)
}

fn nearest(
    pts: &[Point2<f64>],
    used: &[bool],
    p: &Point2<f64>,
    tol: f64,
    phase: Option<&[f64]>,
    from: usize,
) -> Option<usize> {
    let mut best = None;
    let mut bd = tol * tol;
    for (k, q) in pts.iter().enumerate() {
        if used[k] || !compatible(phase, k, from) {
            continue;
        }
        let d = (q - p).norm_squared();
        if d < bd {
            bd = d;
            best = Some(k);
        }
    }
    best
}

/// Grows a lattice from candidate `seed`; `None` when the seed has no lattice neighbours.
pub fn grow_lattice(
    pts: &[Point2<f64>],
    seed: usize,
    tol_frac: f64,
    phase: Option<&[f64]>,
) -> Option<Cells> {
    let s = pts[seed];
    let mut nb: Vec<(f64, usize)> = pts
        .iter()
        .enumerate()
        .filter(|(k, _)| *k != seed && compatible(phase, *k, seed))
        .map(|(k, q)| ((q - s).norm(), k))
        .collect();
    nb.sort_by(|a, b| a.0.total_cmp(&b.0));
    nb.truncate(8);
    let (d1, a) = *nb.first()?;
    if d1 <= 0.0 {
        return None;
    }
    let e1: Vector2<f64> = pts[a] - s;
    let (_, b) = *nb.iter().skip(1).find(|(d, k)| {
        let e: Vector2<f64> = pts[*k] - s;
        let c = e.dot(&e1) / (e.norm() * e1.norm());
        c.abs() < 0.6 && *d < 2.5 * d1
    })?;
    let e2: Vector2<f64> = pts[b] - s;
    let mut cells: Cells = HashMap::new();
    let mut used = vec![false; pts.len()];
    for (c, k) in [((0, 0), seed), ((1, 0), a), ((0, 1), b)] {
        cells.insert(c, k);
        used[k] = true;
    }
    let mut queue: VecDeque<(i32, i32)> = cells.keys().copied().collect();
    while let Some((i, j)) = queue.pop_front() {
        let p = pts[cells[&(i, j)]];
        for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
            let t = (i + di, j + dj);
            if cells.contains_key(&t) {
                continue;
            }
            // Prediction: continue the line through the opposite neighbour, else copy the step
            // of a parallel row/column, else the seed's axes.
            let step: Vector2<f64> = if let Some(&o) = cells.get(&(i - di, j - dj)) {
                p - pts[o]
            } else if let Some(v) = [(dj, di), (-dj, -di)].iter().find_map(|&(si, sj)| {
                let a = cells.get(&(i + si, j + sj))?;
                let b = cells.get(&(i + si + di, j + sj + dj))?;
                Some(pts[*b] - pts[*a])
            }) {
                v
            } else if di != 0 {
                e1 * f64::from(di)
            } else {
                e2 * f64::from(dj)
            };
            let pred = p + step;
            let from = cells[&(i, j)];
            if let Some(k) = nearest(pts, &used, &pred, tol_frac * step.norm(), phase, from) {
                used[k] = true;
                cells.insert(t, k);
                queue.push_back(t);
            }
        }
    }
    Some(cells)
}

/// The only fully filled cols x rows (or rows x cols) window of a larger lattice, re-indexed.
fn full_window(cells: &Cells, cols: usize, rows: usize) -> Option<Cells> {
    let (a, b, x, y) = extent(cells);
    let mut found: Vec<Cells> = Vec::new();
    for (w, h) in [(cols as i32, rows as i32), (rows as i32, cols as i32)] {
        for i0 in a..=x - w + 1 {
            for j0 in b..=y - h + 1 {
                let mut sub = HashMap::new();
                let mut ok = true;
                'c: for i in 0..w {
                    for j in 0..h {
                        match cells.get(&(i0 + i, j0 + j)) {
                            Some(&k) => {
                                sub.insert((i, j), k);
                            }
                            None => {
                                ok = false;
                                break 'c;
                            }
                        }
                    }
                }
                if ok
                    && found.iter().all(|f| {
                        f.values().collect::<std::collections::HashSet<_>>()
                            != sub.values().collect()
                    })
                {
                    found.push(sub);
                }
            }
        }
        if cols == rows {
            break;
        }
    }
    (found.len() == 1).then(|| found.remove(0))
}

fn extent(cells: &Cells) -> (i32, i32, i32, i32) {
    let mut e = (i32::MAX, i32::MAX, i32::MIN, i32::MIN);
    for &(i, j) in cells.keys() {
        e.0 = e.0.min(i);
        e.1 = e.1.min(j);
        e.2 = e.2.max(i);
        e.3 = e.3.max(j);
    }
    e
}

/// Finds a complete `cols` x `rows` lattice among the candidates (tried from the seeds given,
/// best first) and returns candidate indices row-major, with the column axis along +i and a
/// right-handed orientation in the image (u right, v down).
pub fn assemble(
    pts: &[Point2<f64>],
    seeds: &[usize],
    cols: usize,
    rows: usize,
    what: &str,
    phase: Option<&[f64]>,
) -> Result<Vec<usize>, DetectError> {
    let mut best: Option<Cells> = None;
    for &s in seeds {
        let Some(c) = grow_lattice(pts, s, 0.3, phase) else {
            continue;
        };
        let c = full_window(&c, cols, rows).unwrap_or(c);
        let (a, b, x, y) = extent(&c);
        let (w, h) = ((x - a + 1) as usize, (y - b + 1) as usize);
        let full = c.len() == w * h;
        let fits = (w == cols && h == rows) || (w == rows && h == cols);
        if full && fits {
            best = Some(c);
            break;
        }
        if best.as_ref().is_none_or(|b| c.len() > b.len()) {
            best = Some(c);
        }
    }
    let Some(cells) = best else {
        return Err(DetectError::NotFound {
            what: what.to_string(),
            candidates: pts.len(),
        });
    };
    let (a, b, x, y) = extent(&cells);
    let (w, h) = ((x - a + 1) as usize, (y - b + 1) as usize);
    let full = cells.len() == w * h;
    if cells.len() < 4 {
        return Err(DetectError::NotFound {
            what: what.to_string(),
            candidates: pts.len(),
        });
    }
    if !(full && ((w == cols && h == rows) || (w == rows && h == cols))) {
        let hint = if cells.len() < cols * rows {
            " (partial view: target not fully visible, or wrong pattern size?)".to_string()
        } else {
            " (wrong pattern size?)".to_string()
        };
        let hint = if full {
            hint
        } else {
            format!(" with gaps{hint}")
        };
        // Report the found size in the expected orientation (long side first if cols >= rows).
        let (fw, fh) = if (cols >= rows) == (w >= h) {
            (w, h)
        } else {
            (h, w)
        };
        return Err(DetectError::WrongSize {
            found_cols: fw,
            found_rows: fh,
            cols,
            rows,
            hint,
        });
    }
    let swap = !(w == cols && h == rows);
    let get = |c: usize, r: usize| -> usize {
        let (i, j) = if swap {
            (r as i32, c as i32)
        } else {
            (c as i32, r as i32)
        };
        cells[&(a + i, b + j)]
    };
    let mut order: Vec<usize> = (0..rows)
        .flat_map(|r| (0..cols).map(move |c| (c, r)))
        .map(|(c, r)| get(c, r))
        .collect();
    let di = pts[order[1]] - pts[order[0]];
    let dj = pts[order[cols]] - pts[order[0]];
    if di.x * dj.y - di.y * dj.x < 0.0 {
        order = flip_rows(&order, cols, rows);
    }
    Ok(order)
}

/// Reverses the row order of a row-major grid.
pub fn flip_rows(order: &[usize], cols: usize, rows: usize) -> Vec<usize> {
    (0..rows)
        .rev()
        .flat_map(|r| order[r * cols..(r + 1) * cols].to_vec())
        .collect()
}

/// Rotates a row-major grid by 180 degrees (reverses it).
pub fn rotate180<T: Clone>(order: &[T]) -> Vec<T> {
    order.iter().rev().cloned().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assembles_a_perspective_grid_with_clutter() {
        let mut pts = Vec::new();
        for r in 0..6 {
            for c in 0..9 {
                let (x, y) = (f64::from(c), f64::from(r));
                let w = 1.0 + 0.03 * x + 0.02 * y;
                pts.push(Point2::new(
                    100.0 + (30.0 * x + 4.0 * y) / w,
                    80.0 + (28.0 * y - 3.0 * x) / w,
                ));
            }
        }
        pts.push(Point2::new(10.0, 10.0));
        pts.push(Point2::new(500.0, 300.0));
        let order = assemble(&pts, &[20, 0], 9, 6, "checkerboard", None).expect("grid");
        assert_eq!(order.len(), 54);
        let di = pts[order[1]] - pts[order[0]];
        let dj = pts[order[9]] - pts[order[0]];
        assert!(di.x * dj.y - di.y * dj.x > 0.0);
        let e = assemble(&pts[..45], &[20], 9, 6, "checkerboard", None).expect_err("partial");
        assert!(e.to_string().contains("found a 9x5 grid"), "{e}");
    }
}
