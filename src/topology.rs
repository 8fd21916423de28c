//! Mesh topology: vertex neighbourhoods from triangles.

/// One-rings in compressed form: the neighbours of vertex `i` are
/// `neighbours[offsets[i]..offsets[i + 1]]`, sorted, without `i` itself and without repeats.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OneRings {
    offsets: Vec<usize>,
    neighbours: Vec<u32>,
}

impl OneRings {
    /// Builds the one-rings of `vertices` vertices from triangles (indices must be in range).
    /// Vertices in no triangle get an empty ring.
    pub fn new(vertices: usize, triangles: &[[u32; 3]]) -> OneRings {
        let mut degree = vec![0usize; vertices];
        for t in triangles {
            for &k in t {
                degree[k as usize] += 2;
            }
        }
        let mut offsets = Vec::with_capacity(vertices + 1);
        offsets.push(0);
        for d in &degree {
            offsets.push(offsets.last().unwrap() + d);
        }
        let mut fill = offsets[..vertices].to_vec();
        let mut neighbours = vec![0u32; *offsets.last().unwrap()];
        for t in triangles {
            for c in 0..3 {
                let (a, b, d) = (t[c] as usize, t[(c + 1) % 3], t[(c + 2) % 3]);
                neighbours[fill[a]] = b;
                neighbours[fill[a] + 1] = d;
                fill[a] += 2;
            }
        }
        // Sort and deduplicate each ring, compacting in place.
        let mut out = Vec::with_capacity(neighbours.len());
        let mut new_offsets = Vec::with_capacity(vertices + 1);
        new_offsets.push(0);
        for i in 0..vertices {
            let ring = &mut neighbours[offsets[i]..offsets[i + 1]];
            ring.sort_unstable();
            let start = out.len();
            for &k in ring.iter() {
                if k as usize != i && out[start..].last() != Some(&k) {
                    out.push(k);
                }
            }
            new_offsets.push(out.len());
        }
        OneRings {
            offsets: new_offsets,
            neighbours: out,
        }
    }

    /// The neighbours of vertex `i`.
    pub fn ring(&self, i: usize) -> &[u32] {
        &self.neighbours[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Number of vertices.
    pub fn len(&self) -> usize {
        self.offsets.len() - 1
    }

    /// True when there are no vertices.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quad_rings() {
        // Two triangles sharing edge 1-2; vertex 4 isolated.
        let r = OneRings::new(5, &[[0, 1, 2], [2, 1, 3]]);
        assert_eq!(r.ring(0), &[1, 2]);
        assert_eq!(r.ring(1), &[0, 2, 3]);
        assert_eq!(r.ring(2), &[0, 1, 3]);
        assert_eq!(r.ring(3), &[1, 2]);
        assert!(r.ring(4).is_empty());
    }
}
