//! The filter's runtime contract, stated once: every parameter's name, kind, range or choices,
//! default and documentation; the named presets; the statistics' names. [`FilterParams`]'s
//! defaults, presets and checks read these tables, the Python package takes them from
//! `branchfilter._core` (its `_contract.py` is generated from them) and `docs/filter.md` is
//! tested against them.
//!
//! [`FilterParams`]: crate::filter::FilterParams

use crate::error::Error;

/// The largest value of an integer parameter: Python's side passes them as C `int`.
pub const INT31_MAX: u32 = i32::MAX as u32;

/// A parameter's value: an integer or the name of a choice.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Value<'a> {
    Int(u32),
    Name(&'a str),
}

/// What values a parameter takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// An integer in `low..=high`.
    Int { low: u32, high: u32 },
    /// One of these names (the default first).
    Choice(&'static [&'static str]),
}

/// One parameter of the filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Param {
    /// The name, as the Rust field and the Python keyword spell it.
    pub name: &'static str,
    pub kind: Kind,
    /// The product's default (the `"default"` preset).
    pub default: Value<'static>,
    /// The documentation, for `FilterParams`'s docstring (numpy style; Python markup).
    pub doc: &'static str,
    /// The command line's help for the option (`N` is its value).
    pub help: &'static str,
}

impl Param {
    /// Whether `value` is of this parameter's kind and within its range or choices.
    pub fn allows(&self, value: Value<'_>) -> bool {
        match (self.kind, value) {
            (Kind::Int { low, high }, Value::Int(v)) => (low..=high).contains(&v),
            (Kind::Choice(names), Value::Name(n)) => names.contains(&n),
            _ => false,
        }
    }

    /// What [`Param::allows`] allows, in words ("an integer in 9..=18", "one of [...]").
    pub fn allowed(&self) -> String {
        match self.kind {
            Kind::Int { low, high } => format!("an integer in {low}..={high}"),
            Kind::Choice(names) => format!("one of {names:?}"),
        }
    }
}

impl Param {
    /// The error for `value`, which this parameter does not allow.
    pub fn refuse(&self, value: Value<'_>) -> Error {
        Error::InvalidParameter {
            name: self.name,
            value: match value {
                Value::Int(v) => v.to_string(),
                Value::Name(n) => format!("{n:?}"),
            },
            allowed: self.allowed(),
        }
    }
}

const fn int(low: u32, high: u32) -> Kind {
    Kind::Int { low, high }
}

/// Every parameter, in the order of `FilterParams`'s fields and of `docs/filter.md`'s table.
///
/// To add a parameter: add its row here, its field to `filter_params!` in `filter.rs` (same
/// place in the order; a test checks), its value to the `"paper"` preset below if the paper's
/// filter fixes it, its row to `docs/filter.md`'s table and its default to
/// `branchfilter.reference.DEFAULTS`; then rebuild the extension and regenerate the Python side
/// with `.venv/bin/python scripts/gen_contract.py` (`docs/development.md`).
pub const PARAMS: &[Param] = &[
    Param {
        name: "min_area",
        kind: int(0, INT31_MAX),
        default: Value::Int(150),
        doc: "Stage 2: 8-connected components with at most this many pixels are removed.",
        help: "stage 2: after the opening, remove 8-connected components of at most N pixels",
    },
    Param {
        name: "max_hole_area",
        kind: int(0, INT31_MAX),
        default: Value::Int(0),
        doc: "Stage 2: holes (8-connected components of the background that do not reach the \
              image's edge) of at most this many pixels are filled (0: none). A hole becomes a \
              loop of the skeleton, and so two false junctions.",
        help: "stage 2: then fill holes in the mask of at most N pixels (0: none)",
    },
    Param {
        name: "junction_threshold",
        kind: int(9, 18),
        default: Value::Int(13),
        doc: "Stage 4: response of ``[[1,1,1],[1,10,1],[1,1,1]]`` that marks a junction, 9..18 \
              (13: a skeleton pixel with at least three skeleton neighbours).",
        help: "stage 4: a skeleton pixel is a junction when 10 + its number of skeleton \
               neighbours reaches N, 9..18 (13: at least three neighbours)",
    },
    Param {
        name: "overlap_min_runs",
        kind: int(1, INT31_MAX),
        default: Value::Int(2),
        doc: "Stage 5: a column with at least this many vertical foreground runs is an overlap \
              column.",
        help: "stage 5: a column crossing at least N separate vertical runs of foreground is an \
               overlap column",
    },
    Param {
        name: "overlap_radius",
        kind: int(0, INT31_MAX),
        default: Value::Int(30),
        doc: "Stage 5: overlap columns are widened by this many columns on each side.",
        help: "stage 5: also remove N columns on each side of every overlap column",
    },
    Param {
        name: "junction_box",
        kind: int(1, INT31_MAX),
        default: Value::Int(30),
        doc: "Stage 6: side of the square (OpenCV anchor ``k // 2``) stamped around each \
              junction pixel.",
        help: "stage 6: side in pixels of the square removed around each junction pixel",
    },
    Param {
        name: "min_spur_area",
        kind: int(0, INT31_MAX),
        default: Value::Int(20),
        doc: "Stage 8: 8-connected skeleton pieces with at most this many pixels are removed.",
        help: "stage 8: remove spurs, pieces of the safe skeleton of at most N pixels",
    },
    Param {
        name: "overlap_rule",
        kind: Kind::Choice(&["clearance", "columns"]),
        default: Value::Name("clearance"),
        doc: "Stage 5: medial clearance (``docs/clearance.md``): a skeleton pixel is unsafe when \
              another branch's body comes within ``clearance`` pixels of it, in any direction; \
              or the paper's overlap columns.",
        help: "stage 5: 'columns' (the paper: columns crossing several runs) or 'clearance' \
               (medial clearance: skeleton pixels with another branch within --clearance \
               pixels)",
    },
    Param {
        name: "clearance",
        kind: int(0, 65535),
        default: Value::Int(30),
        doc: "Medial clearance: ``D``, the free distance in pixels, 0..65535. No effect with \
              ``overlap_rule=\"columns\"``.",
        help: "medial clearance: free distance in pixels required around the skeleton",
    },
    Param {
        name: "clearance_spur_length",
        kind: int(0, INT31_MAX),
        default: Value::Int(20),
        doc: "Medial clearance: terminal skeleton pieces of at most this many pixels at a \
              junction are pruned before segmenting (0: no pruning). No effect with \
              ``overlap_rule=\"columns\"``.",
        help: "medial clearance: prune skeleton end pieces of at most N pixels at a junction \
               first",
    },
    Param {
        name: "junction_source",
        kind: Kind::Choice(&["auto", "pruned", "skeleton"]),
        default: Value::Name("auto"),
        doc: "Stage 6: box the junctions of the spur-pruned skeleton or of the skeleton (the \
              paper); ``\"pruned\"`` needs ``overlap_rule=\"clearance\"``. ``\"auto\"`` is \
              ``\"pruned\"`` with medial clearance and ``\"skeleton\"`` with the columns, and \
              is resolved on construction.",
        help: "stage 6: box the junctions of the spur-'pruned' skeleton or of the 'skeleton' \
               ('pruned' needs --overlap-rule clearance; 'auto': pruned with clearance, else \
               skeleton)",
    },
    Param {
        name: "clearance_width_percent",
        kind: int(0, 1000),
        default: Value::Int(0),
        doc: "Medial clearance, width-adaptive: in the conflict test the other branch's radius \
              grows by this percentage of its local width (``docs/clearance.md``), 0..1000 (0: \
              fixed ``D``).",
        help: "medial clearance: grow the other branch's radius by N % of its local width (0: \
               fixed)",
    },
    Param {
        name: "junction_width_percent",
        kind: int(0, 1000),
        default: Value::Int(0),
        doc: "Medial clearance, width-adaptive: each junction box grows on every side by this \
              percentage of the branch width at its junction pixel, 0..1000 (0: fixed box).",
        help: "medial clearance: grow each junction box on every side by N % of the branch \
               width at its junction (0: fixed)",
    },
    Param {
        name: "spur_width_percent",
        kind: int(0, 1000),
        default: Value::Int(0),
        doc: "Medial clearance, width-adaptive: terminal pieces up to ``clearance_spur_length`` \
              plus this percentage of the branch width at their junction are spurs, 0..1000 (0: \
              fixed).",
        help: "medial clearance: the spur limit is --clearance-spur-length plus N % of the \
               branch width at the spur's junction (0: fixed)",
    },
    Param {
        name: "junction_merge_percent",
        kind: int(0, 1000),
        default: Value::Int(0),
        doc: "Medial clearance: junctions joined by a skeleton piece of at most this percentage \
              of the branch width at its junctions are one junction, the piece boxed with them \
              (a crossing's two forks become one), 0..1000 (0: no merging).",
        help: "medial clearance: junctions joined by a skeleton piece of at most N % of the \
               branch width at its junctions are one junction (0: no merging)",
    },
    Param {
        name: "clearance_fold_percent",
        kind: int(0, 1000),
        default: Value::Int(150),
        doc: "Medial clearance: a segment pixel also conflicts with a pixel of its own segment \
              that is within reach when the steps between them along the segment are more than \
              this percentage of their Chebyshev distance and of the branch width, where a \
              segment turns back on itself (two close branches joined at one end), 0..1000 \
              (0: never).",
        help: "medial clearance: a segment that turns back within reach conflicts with itself \
               where the way between two pixels along it is more than N % of the way straight \
               across and of the branch width (0: never)",
    },
];

/// Named parameter sets, as the values they change from the defaults: `"default"` is the
/// product's (medial clearance, pruned junctions); `"paper"` is every value of the paper's
/// Algorithm A1, bit for bit.
pub const PRESETS: &[(&str, &[(&str, Value<'static>)])] = &[
    ("default", &[]),
    (
        "paper",
        &[
            ("min_area", Value::Int(150)),
            ("max_hole_area", Value::Int(0)),
            ("junction_threshold", Value::Int(13)),
            ("overlap_min_runs", Value::Int(2)),
            ("overlap_radius", Value::Int(30)),
            ("junction_box", Value::Int(30)),
            ("min_spur_area", Value::Int(20)),
            ("overlap_rule", Value::Name("columns")),
            ("junction_source", Value::Name("skeleton")),
            ("clearance_width_percent", Value::Int(0)),
            ("junction_width_percent", Value::Int(0)),
            ("spur_width_percent", Value::Int(0)),
            ("junction_merge_percent", Value::Int(0)),
            ("clearance_fold_percent", Value::Int(0)),
        ],
    ),
];

/// The names of the filter's statistics, in the order of `FilterStats::values`.
pub const STAT_NAMES: [&str; 10] = [
    "skeleton_length",
    "refined_length",
    "safe_ratio",
    "junction_pixels",
    "junction_count",
    "overlap_columns",
    "removed_overlap_area",
    "removed_area",
    "clearance_conflicts",
    "pruned_spurs",
];

/// The parameter called `name`.
pub fn param(name: &str) -> Option<&'static Param> {
    PARAMS.iter().find(|p| p.name == name)
}

/// The values the preset called `name` sets.
pub fn preset(name: &str) -> Option<&'static [(&'static str, Value<'static>)]> {
    PRESETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|&(_, values)| values)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_presets_are_allowed_values_of_known_parameters() {
        for p in PARAMS {
            assert!(p.allows(p.default), "{}", p.name);
            if let Kind::Choice(names) = p.kind {
                assert_eq!(
                    Value::Name(names[0]),
                    p.default,
                    "{}: default first",
                    p.name
                );
            }
        }
        for (name, values) in PRESETS {
            for &(param_name, value) in *values {
                let p = param(param_name).unwrap_or_else(|| panic!("{name}: {param_name}"));
                assert!(p.allows(value), "{name}: {param_name}");
            }
        }
        let mut names: Vec<_> = PARAMS.iter().map(|p| p.name).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), PARAMS.len(), "parameter names are unique");
    }

    #[test]
    fn allowed_values_are_checked_by_kind() {
        let threshold = param("junction_threshold").unwrap();
        assert!(threshold.allows(Value::Int(9)) && threshold.allows(Value::Int(18)));
        assert!(!threshold.allows(Value::Int(8)) && !threshold.allows(Value::Int(19)));
        assert!(!threshold.allows(Value::Name("13")));
        assert_eq!(threshold.allowed(), "an integer in 9..=18");
        let rule = param("overlap_rule").unwrap();
        assert!(rule.allows(Value::Name("columns")) && !rule.allows(Value::Name("Columns")));
        assert_eq!(rule.allowed(), r#"one of ["clearance", "columns"]"#);
        assert!(param("nope").is_none() && preset("nope").is_none());
    }
}
