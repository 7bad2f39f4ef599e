//! Deletion tables of the two thinning algorithms, indexed by the 8-neighbourhood code of
//! `image::neighbourhood` (1 NW, 2 N, 4 NE, 8 E, 16 SE, 32 S, 64 SW, 128 W).
//!
//! Each entry is a two-bit mask: bit 0 set means "delete in the first sub-iteration", bit 1
//! "delete in the second".

/// scikit-image 0.26's table for `skeletonize` (`_skeletonize_various_cy.pyx`), as shipped there.
///
/// It is Zhang and Suen's 1984 rule with 25 entries changed; [`zhang_table`] rebuilds it from the
/// rule and the list of changes, and a unit test checks that the two agree.
#[rustfmt::skip]
pub const ZHANG: [u8; 256] = [
    0, 0, 0, 1, 0, 0, 1, 3, 0, 0, 3, 1, 1, 0, 1, 3,
    0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 2, 0, 3, 0, 3, 3,
    0, 0, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 3, 0, 2, 2,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 2, 0, 0, 0,
    3, 0, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, 3, 0, 2, 0,
    0, 0, 3, 1, 0, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 1,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1,
    3, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 3, 1, 3, 0, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 1,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 3, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0,
    3, 3, 0, 1, 0, 0, 0, 0, 2, 2, 0, 0, 2, 0, 0, 0,
];

/// The entries where scikit-image departs from the 1984 conditions: `(code, scikit-image's value)`.
///
/// Most are two-pixel-thick line ends (two adjacent neighbours), which scikit-image deletes in only
/// one of the two sub-iterations, and L-shaped corners (N and E set, say) that it deletes although
/// the 1984 crossing number calls them 2.
#[rustfmt::skip]
pub const ZHANG_SCIKIT_IMAGE_CHANGES: [(u8, u8); 25] = [
    (3, 1), (6, 1), (10, 3), (11, 1), (12, 1),
    (14, 1), (24, 2), (26, 2), (40, 3), (48, 0),
    (56, 2), (96, 2), (104, 2), (108, 2), (129, 0),
    (130, 3), (131, 1), (134, 1), (160, 3), (161, 1),
    (176, 2), (192, 2), (194, 1), (198, 1), (224, 2),
];

/// The table of a `const fn(u8) -> u8` over all 256 codes (a macro: const fns cannot take
/// function pointers).
macro_rules! tabulate {
    ($rule:ident) => {{
        let mut table = [0u8; 256];
        let mut code = 0;
        while code < 256 {
            table[code] = $rule(code as u8);
            code += 1;
        }
        table
    }};
}

/// The eight neighbour bits of a code, NW first, clockwise.
const fn bits(code: u8) -> [u8; 8] {
    let mut out = [0; 8];
    let mut k = 0;
    while k < 8 {
        out[k] = (code >> k) & 1;
        k += 1;
    }
    out
}

/// Zhang and Suen's conditions (Comm. ACM 27(3), 1984) for one neighbourhood code.
///
/// With P2..P9 the neighbours clockwise from north: delete when 2 <= B <= 6 and A == 1 (B the
/// number of foreground neighbours, A the number of 0 -> 1 transitions around the ring), and in the
/// first sub-iteration P2·P4·P6 = P4·P6·P8 = 0, in the second P2·P4·P8 = P2·P6·P8 = 0.
pub const fn zhang_suen_1984(code: u8) -> u8 {
    let n = bits(code);
    // P2..P9 in the paper's order: N, NE, E, SE, S, SW, W, NW.
    let ring = [n[1], n[2], n[3], n[4], n[5], n[6], n[7], n[0]];
    let (p2, p4, p6, p8) = (ring[0], ring[2], ring[4], ring[6]);
    let mut b = 0;
    let mut a = 0;
    let mut i = 0;
    while i < 8 {
        b += ring[i];
        if ring[i] == 0 && ring[(i + 1) % 8] == 1 {
            a += 1;
        }
        i += 1;
    }
    if !(2 <= b && b <= 6 && a == 1) {
        return 0;
    }
    let first = p2 * p4 * p6 == 0 && p4 * p6 * p8 == 0;
    let second = p2 * p4 * p8 == 0 && p2 * p6 * p8 == 0;
    (first as u8) | ((second as u8) << 1)
}

/// The 1984 rule with scikit-image's changes applied: equals [`ZHANG`].
pub const fn zhang_table() -> [u8; 256] {
    let mut table = ZHANG_SUEN_1984;
    let mut i = 0;
    while i < ZHANG_SCIKIT_IMAGE_CHANGES.len() {
        let (code, value) = ZHANG_SCIKIT_IMAGE_CHANGES[i];
        table[code as usize] = value;
        i += 1;
    }
    table
}

/// The 1984 rule alone, as `cv2.ximgproc.thinning(THINNING_ZHANGSUEN)` applies it.
pub const ZHANG_SUEN_1984: [u8; 256] = tabulate!(zhang_suen_1984);

/// `cv2.ximgproc.thinning(THINNING_GUOHALL)`: scikit-image's Guo–Hall conditions with the two
/// sub-iterations in the other order (OpenCV's first removes south-west boundary pixels).
pub const OPENCV_GUO_HALL: [u8; 256] = swap_sub_iterations(GUO_HALL);

const fn swap_sub_iterations(table: [u8; 256]) -> [u8; 256] {
    let mut out = [0u8; 256];
    let mut code = 0;
    while code < 256 {
        out[code] = (table[code] >> 1) | ((table[code] & 1) << 1);
        code += 1;
    }
    out
}

/// Guo and Hall's algorithm A1 (Comm. ACM 32(3), 1989) as scikit-image 0.26's `thin` builds it
/// (`_generate_thin_luts`): conditions G1, G2 and G3 (first sub-iteration) or G3' (second).
pub const GUO_HALL: [u8; 256] = tabulate!(guo_hall);

const fn guo_hall(code: u8) -> u8 {
    let n = bits(code);
    // Guo and Hall number the neighbours counter-clockwise from the east: x1 = E, x2 = NE, ...
    let x = [
        n[3] == 1,
        n[2] == 1,
        n[1] == 1,
        n[0] == 1,
        n[7] == 1,
        n[6] == 1,
        n[5] == 1,
        n[4] == 1,
    ];
    // G1: exactly one 4-connected run of foreground around the ring (the crossing number is 1).
    let mut crossings = 0;
    let mut i = 0;
    while i < 8 {
        if !x[i] && (x[i + 1] || x[(i + 2) % 8]) {
            crossings += 1;
        }
        i += 2;
    }
    // G2: 2 <= min(N1, N2) <= 3, counting foreground pairs on either side of each odd neighbour.
    let (mut n1, mut n2) = (0, 0);
    let mut k = 1;
    while k < 8 {
        if x[k] || x[k - 1] {
            n1 += 1;
        }
        if x[k] || x[(k + 1) % 8] {
            n2 += 1;
        }
        k += 2;
    }
    let n = if n1 < n2 { n1 } else { n2 };
    let g12 = crossings == 1 && (n == 2 || n == 3);
    // G3 and G3': the pixel is not on the north-east (resp. south-west) boundary.
    let g3 = !((x[1] || x[2] || !x[7]) && x[0]);
    let g3p = !((x[5] || x[6] || !x[3]) && x[4]);
    ((g12 && g3) as u8) | (((g12 && g3p) as u8) << 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_zhang_table_equals_the_shipped_one() {
        assert_eq!(zhang_table(), ZHANG);
    }

    #[test]
    fn scikit_image_changes_are_real_changes() {
        for (code, value) in ZHANG_SCIKIT_IMAGE_CHANGES {
            assert_ne!(zhang_suen_1984(code), value, "code {code}");
        }
    }

    #[test]
    fn interior_and_isolated_pixels_are_never_deleted() {
        for table in [ZHANG, GUO_HALL, ZHANG_SUEN_1984, OPENCV_GUO_HALL] {
            assert_eq!(table[0], 0);
            assert_eq!(table[255], 0);
        }
    }

    #[test]
    fn guo_hall_matches_scikit_image_entries() {
        // Indices where scikit-image's G123_LUT / G123P_LUT hold 1, in its own bit order
        // (1 E, 2 NE, 4 N, 8 NW, 16 W, 32 SW, 64 S, 128 SE), first row of each table.
        let to_canonical = |g: u8| -> u8 {
            let b = |k: u32| (g >> k) & 1;
            b(3) | b(2) << 1 | b(1) << 2 | b(0) << 3 | b(7) << 4 | b(6) << 5 | b(5) << 6 | b(4) << 7
        };
        for g in [14u8, 20, 22, 28, 30] {
            assert_eq!(GUO_HALL[to_canonical(g) as usize] & 1, 1, "G123_LUT[{g}]");
        }
        for g in [0u8, 1, 13, 15, 21] {
            assert_eq!(GUO_HALL[to_canonical(g) as usize] & 1, 0, "G123_LUT[{g}]");
        }
    }
}
