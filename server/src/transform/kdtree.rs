//! A k-d tree over cluster centres, queried with a per-query diagonal metric
//! `d_a(q, c)² = Σ_i a_i (q_i − c_i)²`.
//!
//! The metric changes from point to point (each point has its own weights), but it is always
//! axis-aligned: the part of a half-space `c_s ≥ t` closest to q is at weighted distance
//! `√(a_s) · |q_s − t|` along axis s alone, and the incremental bound of Arya & Mount (the sum
//! over the axes already cut of `a_s · offset_s²`) stays a lower bound of the distance to every
//! centre behind a cut. So the usual branch-and-bound search is exact for any positive `a`;
//! strongly anisotropic weights only make it prune less.
//!
//! Ties are broken by the smaller centre index, so the answer does not depend on the tree's
//! shape or the visiting order.

/// Centres per leaf.
const LEAF: usize = 8;

#[derive(Clone, Copy, Debug)]
enum Node {
    Inner { axis: u32, split: f32, left: u32, right: u32 },
    Leaf { start: u32, end: u32 },
}

/// The two nearest centres found so far: `(squared distance, index)`, best first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Nearest2 {
    pub d1: f32,
    pub i1: u32,
    pub d2: f32,
    pub i2: u32,
}

impl Nearest2 {
    pub const EMPTY: Nearest2 = Nearest2 { d1: f32::INFINITY, i1: u32::MAX, d2: f32::INFINITY, i2: u32::MAX };

    #[inline]
    fn offer(&mut self, d: f32, i: u32) {
        if i == self.i1 || i == self.i2 {
            return;
        }
        if d < self.d1 || (d == self.d1 && i < self.i1) {
            self.d2 = self.d1;
            self.i2 = self.i1;
            self.d1 = d;
            self.i1 = i;
        } else if d < self.d2 || (d == self.d2 && i < self.i2) {
            self.d2 = d;
            self.i2 = i;
        }
    }
}

struct Bounded {
    d1: f32,
    i1: u32,
    lower: f32,
}

pub struct KdTree {
    dims: usize,
    nodes: Vec<Node>,
    /// Centre coordinates in leaf order, `dims` per centre.
    coords: Vec<f32>,
    /// Original index of each centre in leaf order.
    index: Vec<u32>,
}

impl KdTree {
    /// Builds the tree over `centres` (`k × dims`, row-major).
    pub fn build(centres: &[f32], dims: usize) -> KdTree {
        let k = centres.len().checked_div(dims).unwrap_or(0);
        let mut order: Vec<u32> = (0..k as u32).collect();
        let mut nodes = Vec::with_capacity(2 * k / LEAF + 2);
        if k > 0 {
            build_node(centres, dims, &mut order, 0, &mut nodes);
        }
        let mut coords = Vec::with_capacity(k * dims);
        for &i in &order {
            coords.extend_from_slice(&centres[i as usize * dims..(i as usize + 1) * dims]);
        }
        KdTree { dims, nodes, coords, index: order }
    }

    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// The nearest and second nearest centres to `q` under the weights `a` (squared distances).
    /// `init` may carry known candidates (e.g. the current centre) to prune from the start.
    pub fn nearest2(&self, q: &[f32], a: &[f32], init: Nearest2) -> Nearest2 {
        let mut best = init;
        if self.nodes.is_empty() {
            return best;
        }
        let mut off = [0f32; super::MAX_MODALITIES];
        self.search(0, q, a, &mut off[..self.dims], 0.0, &mut best);
        best
    }

    /// The nearest centre to `q` under the weights `a`, starting from a known candidate
    /// `(d, i)` (squared distance, index; `(∞, u32::MAX)` for none), plus a lower bound on the
    /// squared distance of every other centre: the smallest of the distances computed and of
    /// the bounds of the subtrees pruned. Cheaper than [`KdTree::nearest2`] (it prunes with the
    /// best distance, not the second best) and enough for Hamerly's test.
    pub fn nearest_bounded(&self, q: &[f32], a: &[f32], d: f32, i: u32) -> (f32, u32, f32) {
        let mut st = Bounded { d1: d, i1: i, lower: f32::INFINITY };
        if !self.nodes.is_empty() {
            let mut off = [0f32; super::MAX_MODALITIES];
            self.search1(0, q, a, &mut off[..self.dims], 0.0, &mut st);
        }
        (st.d1, st.i1, st.lower)
    }

    fn search1(&self, node: usize, q: &[f32], a: &[f32], off: &mut [f32], rd: f32, st: &mut Bounded) {
        match self.nodes[node] {
            Node::Leaf { start, end } => {
                let d = self.dims;
                for j in start as usize..end as usize {
                    let c = &self.coords[j * d..(j + 1) * d];
                    let mut s = 0f32;
                    for t in 0..d {
                        let e = q[t] - c[t];
                        s += a[t] * e * e;
                    }
                    let idx = self.index[j];
                    if idx == st.i1 {
                        continue;
                    }
                    if s < st.d1 || (s == st.d1 && idx < st.i1) {
                        // The old best becomes one of the others.
                        st.lower = st.lower.min(st.d1);
                        st.d1 = s;
                        st.i1 = idx;
                    } else {
                        st.lower = st.lower.min(s);
                    }
                }
            }
            Node::Inner { axis, split, left, right } => {
                let ax = axis as usize;
                let diff = q[ax] - split;
                let (near, far) = if diff < 0.0 { (left, right) } else { (right, left) };
                self.search1(near as usize, q, a, off, rd, st);
                let old = off[ax];
                let new_rd = rd - a[ax] * old * old + a[ax] * diff * diff;
                if new_rd <= st.d1 {
                    off[ax] = diff;
                    self.search1(far as usize, q, a, off, new_rd, st);
                    off[ax] = old;
                } else {
                    // Every centre behind this cut is at least `new_rd` away.
                    st.lower = st.lower.min(new_rd);
                }
            }
        }
    }

    fn search(&self, node: usize, q: &[f32], a: &[f32], off: &mut [f32], rd: f32, best: &mut Nearest2) {
        match self.nodes[node] {
            Node::Leaf { start, end } => {
                let d = self.dims;
                for j in start as usize..end as usize {
                    let c = &self.coords[j * d..(j + 1) * d];
                    let mut s = 0f32;
                    for t in 0..d {
                        let e = q[t] - c[t];
                        s += a[t] * e * e;
                    }
                    if s <= best.d2 {
                        best.offer(s, self.index[j]);
                    }
                }
            }
            Node::Inner { axis, split, left, right } => {
                let ax = axis as usize;
                let diff = q[ax] - split;
                let (near, far) = if diff < 0.0 { (left, right) } else { (right, left) };
                self.search(near as usize, q, a, off, rd, best);
                let old = off[ax];
                let new_rd = rd - a[ax] * old * old + a[ax] * diff * diff;
                // `<=` keeps equal-distance centres with a smaller index reachable.
                if new_rd <= best.d2 {
                    off[ax] = diff;
                    self.search(far as usize, q, a, off, new_rd, best);
                    off[ax] = old;
                }
            }
        }
    }
}

fn build_node(centres: &[f32], dims: usize, order: &mut [u32], base: usize, nodes: &mut Vec<Node>) -> u32 {
    let id = nodes.len() as u32;
    if order.len() <= LEAF {
        nodes.push(Node::Leaf { start: base as u32, end: (base + order.len()) as u32 });
        return id;
    }
    // Split the axis of largest spread at the median.
    let mut axis = 0;
    let mut spread = -1f32;
    for t in 0..dims {
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for &i in order.iter() {
            let v = centres[i as usize * dims + t];
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if hi - lo > spread {
            spread = hi - lo;
            axis = t;
        }
    }
    if spread <= 0.0 {
        // All centres coincide: one leaf, however many.
        nodes.push(Node::Leaf { start: base as u32, end: (base + order.len()) as u32 });
        return id;
    }
    let mid = order.len() / 2;
    let key = |i: &u32| (centres[*i as usize * dims + axis], *i);
    order
        .select_nth_unstable_by(mid, |x, y| key(x).partial_cmp(&key(y)).unwrap_or(std::cmp::Ordering::Equal));
    let split = centres[order[mid] as usize * dims + axis];
    nodes.push(Node::Inner { axis: axis as u32, split, left: 0, right: 0 });
    let (lo, hi) = order.split_at_mut(mid);
    let left = build_node(centres, dims, lo, base, nodes);
    let right = build_node(centres, dims, hi, base + mid, nodes);
    nodes[id as usize] = Node::Inner { axis: axis as u32, split, left, right };
    id
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(centres: &[f32], dims: usize, q: &[f32], a: &[f32]) -> Nearest2 {
        let mut b = Nearest2::EMPTY;
        for (i, c) in centres.chunks(dims).enumerate() {
            let mut d = 0f32;
            for t in 0..dims {
                let e = q[t] - c[t];
                d += a[t] * e * e;
            }
            b.offer(d, i as u32);
        }
        b
    }

    #[test]
    fn matches_brute_force_with_anisotropic_weights() {
        let mut s = 12345u64;
        let mut r = || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        for dims in [1, 2, 3, 5] {
            let centres: Vec<f32> = (0..500 * dims).map(|_| (r() * 20.0).floor() / 20.0).collect();
            let tree = KdTree::build(&centres, dims);
            for _ in 0..300 {
                let q: Vec<f32> = (0..dims).map(|_| r()).collect();
                let a: Vec<f32> = (0..dims).map(|_| 0.001 + r() * r() * 100.0).collect();
                let got = tree.nearest2(&q, &a, Nearest2::EMPTY);
                let want = brute(&centres, dims, &q, &a);
                assert_eq!((got.i1, got.i2), (want.i1, want.i2), "dims {dims}");
                assert_eq!((got.d1, got.d2), (want.d1, want.d2));
                // The bounded search: the same nearest, and a lower bound below the second.
                let start = (r() * 500.0) as u32;
                let c = &centres[start as usize * dims..(start as usize + 1) * dims];
                let mut ds = 0f32;
                for t in 0..dims {
                    let e = q[t] - c[t];
                    ds += a[t] * e * e;
                }
                let (d1, i1, lower) = tree.nearest_bounded(&q, &a, ds, start);
                assert_eq!((d1, i1), (want.d1, want.i1));
                assert!(lower <= want.d2 * (1.0 + 1e-5) && lower >= d1, "{lower} vs {} {}", want.d1, want.d2);
            }
        }
    }
}
