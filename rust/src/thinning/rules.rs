//! The deletion tables of [`super::lut`] as boolean logic on words: bit `i` of each input is one
//! neighbour of pixel `i`, so one evaluation judges 64 pixels.
//!
//! Each rule is a minimal sum of products of its table's entries (found with a logic minimizer),
//! with the literals that its products share factored out: Zhang's first sub-iteration takes 56
//! operations instead of 94, and the evaluation is most of the kernel's time. The pixel itself is not an input: a background pixel has nothing to delete, and the caller
//! masks the result with the pixel word. `rules_equal_the_tables` checks all 256 neighbourhoods.

/// The eight neighbour words of 64 pixels.
#[derive(Clone, Copy, Debug)]
pub(super) struct Neighbours {
    pub nw: u64,
    pub n: u64,
    pub ne: u64,
    pub e: u64,
    pub se: u64,
    pub s: u64,
    pub sw: u64,
    pub w: u64,
}

impl Neighbours {
    /// The planes clockwise from the north-west, to name them in one line.
    #[inline(always)]
    fn planes(self) -> [u64; 8] {
        [
            self.nw, self.n, self.ne, self.e, self.se, self.s, self.sw, self.w,
        ]
    }

    /// The neighbourhoods turned by 180 degrees.
    #[inline(always)]
    fn turned(self) -> Self {
        let [nw, n, ne, e, se, s, sw, w] = self.planes();
        Self {
            nw: se,
            n: s,
            ne: sw,
            e: w,
            se: nw,
            s: n,
            sw: ne,
            w: e,
        }
    }
}

/// Which pixels each sub-iteration deletes, as `lut`'s bit 0 (`first`) and bit 1 (`second`).
pub(super) trait Rule {
    fn first(x: Neighbours) -> u64;

    /// By default the first sub-iteration on the turned neighbourhoods, as in Zhang and Suen's
    /// and Guo and Hall's rules.
    #[inline(always)]
    fn second(x: Neighbours) -> u64 {
        Self::first(x.turned())
    }
}

/// [`super::lut::ZHANG`], scikit-image's variant, which is not symmetric under the turn.
pub(super) struct Zhang;

impl Rule for Zhang {
    #[inline(always)]
    fn first(x: Neighbours) -> u64 {
        let [nw, n, ne, e, se, s, sw, w] = x.planes();
        !se & (n & (!s & (!sw & (!w & (e | ne | nw)) | w & (!e | (ne & nw))) | !e & nw & sw & w)
            | !ne & (w & (!e & ((nw & sw) | (!n & !sw & s))) | !n & !nw & !sw & !w & e & s))
            | s & (!ne & (sw & (!e & ((nw & w) | (!n & !nw & se)) | !n & !nw & !w & se))
                | !n & !nw & !w & e & ne & se)
            | !sw & (!s & (ne & (e & ((n & nw) | (!nw & !w)))))
    }

    #[inline(always)]
    fn second(x: Neighbours) -> u64 {
        let [nw, n, ne, e, se, s, sw, w] = x.planes();
        !nw & (e
            & (!w & (s & (!n & (sw | !ne) | ne & se) | !sw & (!s & (se | (!ne & n))))
                | !n & s & se & sw)
            | !ne & (s & (!n & ((!w & sw) | (!e & w))) | !e & !s & !se & !sw & n & w))
            | n & (!sw & (ne & (!w & ((e & se) | (!s & !se & nw)) | !e & !s & !se & nw))
                | !e & !s & !se & nw & sw & w)
            | w & (!ne & (!n & (sw & ((s & se) | (!e & !se)))))
    }
}

/// [`super::lut::ZHANG_SUEN_1984`].
pub(super) struct ZhangSuen1984;

impl Rule for ZhangSuen1984 {
    #[inline(always)]
    fn first(x: Neighbours) -> u64 {
        let [nw, n, ne, e, se, s, sw, w] = x.planes();
        !s & (!sw & (ne & (n & ((e & nw) | (!se & !w)) | !nw & !w & e) | !e & !se & n & nw)
            | w & (!se & (nw & ((n & ne) | (!e & !ne)))))
            | !n & (!nw & (s & (!w & (se & (e | !ne)) | !e & !ne & sw) | !sw & !w & e & se)
                | !e & !ne & !se & sw & w)
            | w & (!e & (sw & (nw & ((!se & n) | (!ne & s)))))
    }
}

/// [`super::lut::GUO_HALL`].
pub(super) struct GuoHall;

impl Rule for GuoHall {
    #[inline(always)]
    fn first(x: Neighbours) -> u64 {
        let [nw, n, ne, e, se, s, sw, w] = x.planes();
        !ne & (s & (se & (!n & (!nw & (e | sw) | w)) | !e & w) | !e & !se & nw & sw & w)
            | !se & (n & (!e & (w | (!s & !sw & ne & nw))))
    }
}

/// [`super::lut::OPENCV_GUO_HALL`]: Guo–Hall with the sub-iterations swapped.
pub(super) struct OpenCvGuoHall;

impl Rule for OpenCvGuoHall {
    #[inline(always)]
    fn first(x: Neighbours) -> u64 {
        GuoHall::second(x)
    }

    #[inline(always)]
    fn second(x: Neighbours) -> u64 {
        GuoHall::first(x)
    }
}

#[cfg(test)]
mod tests {
    use super::super::lut;
    use super::*;

    /// Checks a rule on all 256 codes, 64 at a time: pixel `i` of round `r` has code `64 r + i`.
    fn assert_rule<R: Rule>(table: &[u8; 256], name: &str) {
        for round in 0..4 {
            let word =
                |bit: u32| (0..64u64).fold(0, |acc, i| acc | (((64 * round + i) >> bit) & 1) << i);
            // Code bits as `image::neighbourhood`: 1 NW, 2 N, 4 NE, 8 E, 16 SE, 32 S, 64 SW, 128 W.
            let x = Neighbours {
                nw: word(0),
                n: word(1),
                ne: word(2),
                e: word(3),
                se: word(4),
                s: word(5),
                sw: word(6),
                w: word(7),
            };
            for (sub, got) in [(0, R::first(x)), (1, R::second(x))] {
                for i in 0..64 {
                    let code = (64 * round + i) as usize;
                    assert_eq!(
                        (got >> i) & 1,
                        u64::from(table[code] >> sub & 1),
                        "{name}, sub-iteration {sub}, code {code}"
                    );
                }
            }
        }
    }

    #[test]
    fn rules_equal_the_tables() {
        assert_rule::<Zhang>(&lut::ZHANG, "Zhang");
        assert_rule::<ZhangSuen1984>(&lut::ZHANG_SUEN_1984, "Zhang-Suen 1984");
        assert_rule::<GuoHall>(&lut::GUO_HALL, "Guo-Hall");
        assert_rule::<OpenCvGuoHall>(&lut::OPENCV_GUO_HALL, "OpenCV Guo-Hall");
    }
}
