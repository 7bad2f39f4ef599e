//! The topology-guided structural filter (Algorithm A1 of the paper), stage by stage as
//! `docs/filter.md` pins it.

use std::time::Instant;

use ndarray::{Array1, Array2, ArrayView2};

use crate::clearance::{
    merge_junctions, relieved_clearance, width_boxes, ColumnDistances, Relief, Rule,
};
use crate::contract::{self, Value};
use crate::error::{Error, Result};
use crate::image::BinaryImage;
use crate::junction_points::junction_points;
use crate::label::{
    components_touching, fill_small_holes, keep_large, label8, label8_excluding,
    remove_small_components,
};
use crate::morphology::{dilate_box, open_cross};
use crate::parallel;
use crate::thinning::{thin_in_place, Method};
use crate::topology::{column_runs, fill_columns, junctions, overlap_columns};

/// Declares [`FilterParams`] and its conversions from and to the contract's named values, so
/// that the field list is written once (a test checks it against [`contract::PARAMS`]).
macro_rules! filter_params {
    ($(#[$meta:meta])* pub struct FilterParams { $($field:ident: $ty:ty,)+ }) => {
        $(#[$meta])*
        pub struct FilterParams {
            $(pub $field: $ty,)+
        }

        impl FilterParams {
            /// Every value with its parameter's name, in the order of [`contract::PARAMS`].
            pub fn values(&self) -> Vec<(&'static str, Value<'static>)> {
                vec![$((stringify!($field), ParamValue::to_value(self.$field)),)+]
            }

            /// The parameters `value(name)` gives; None where one is not of its field's kind.
            fn from_lookup<'a>(value: impl Fn(&str) -> Value<'a>) -> Option<Self> {
                Some(Self {
                    $($field: ParamValue::from_value(value(stringify!($field)))?,)+
                })
            }
        }
    };
}

filter_params! {
    /// The filter's parameters. Their ranges, defaults, presets and documentation are the
    /// table [`contract::PARAMS`]; [`FilterParams::default`] and [`FilterParams::paper`] read it.
    #[derive(Clone, Copy, Debug, PartialEq, Eq)]
    pub struct FilterParams {
        min_area: u32,
        max_hole_area: u32,
        junction_threshold: u32,
        overlap_min_runs: u32,
        overlap_radius: u32,
        junction_box: u32,
        min_spur_area: u32,
        overlap_rule: OverlapRule,
        clearance: u32,
        clearance_spur_length: u32,
        junction_source: JunctionSource,
        clearance_width_percent: u32,
        junction_width_percent: u32,
        spur_width_percent: u32,
        junction_merge_percent: u32,
        clearance_fold_percent: u32,
    }
}

/// A field type of [`FilterParams`], as a contract [`Value`].
trait ParamValue: Sized {
    fn to_value(self) -> Value<'static>;
    fn from_value(value: Value<'_>) -> Option<Self>;
}

impl ParamValue for u32 {
    fn to_value(self) -> Value<'static> {
        Value::Int(self)
    }
    fn from_value(value: Value<'_>) -> Option<Self> {
        match value {
            Value::Int(v) => Some(v),
            Value::Name(_) => None,
        }
    }
}

impl Default for FilterParams {
    /// The product's defaults (the `"default"` preset): the paper's values with medial clearance
    /// in stage 5, folds at 150 %, and the junctions of the spur-pruned skeleton in stage 6
    /// (`docs/clearance.md`).
    fn default() -> Self {
        Self::preset("default").expect("the contract's defaults are valid")
    }
}

impl FilterParams {
    /// The paper's values (the `"paper"` preset): overlap columns in stage 5, the skeleton's
    /// junctions in stage 6.
    pub fn paper() -> Self {
        Self::preset("paper").expect("the contract's paper preset is valid")
    }

    /// The parameters of the preset `name` ([`contract::PRESETS`]).
    pub fn preset(name: &str) -> Result<Self> {
        Self::from_values(name, [])
    }

    /// The parameters of the preset `preset`, then `values` over them, checked against
    /// [`contract::PARAMS`]. `junction_source` `"auto"` resolves here: `"pruned"` under medial
    /// clearance, `"skeleton"` under the paper's columns.
    pub fn from_values<'a>(
        preset: &str,
        values: impl IntoIterator<Item = (&'a str, Value<'a>)>,
    ) -> Result<Self> {
        let overrides = contract::preset(preset).ok_or_else(|| Error::InvalidParameter {
            name: "preset",
            value: format!("{preset:?}"),
            allowed: format!(
                "one of {:?}",
                contract::PRESETS
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
            ),
        })?;
        let mut chosen: Vec<(&str, Value<'a>)> = contract::PARAMS
            .iter()
            .map(|p| (p.name, p.default))
            .collect();
        for (name, value) in overrides.iter().copied().chain(values) {
            let Some(i) = contract::PARAMS.iter().position(|p| p.name == name) else {
                let known: Vec<_> = contract::PARAMS.iter().map(|p| p.name).collect();
                return Err(Error::UnknownParameter {
                    name: name.to_string(),
                    known: known.join(", "),
                });
            };
            let param = &contract::PARAMS[i];
            if !param.allows(value) {
                return Err(param.refuse(value));
            }
            chosen[i].1 = value;
        }
        let lookup = |name: &str| {
            let value = chosen.iter().find(|(n, _)| *n == name).map(|&(_, v)| v);
            match (name, value) {
                ("junction_source", Some(Value::Name("auto"))) => {
                    let columns = lookup_rule(&chosen) == Some(OverlapRule::Columns);
                    Value::Name(if columns { "skeleton" } else { "pruned" })
                }
                (_, value) => value.expect("every field is a parameter of the contract"),
            }
        };
        let params = Self::from_lookup(lookup).expect("values of the contract's kinds");
        params.validate()?;
        Ok(params)
    }
}

/// The overlap rule among the chosen values.
fn lookup_rule(chosen: &[(&str, Value<'_>)]) -> Option<OverlapRule> {
    chosen
        .iter()
        .find(|(n, _)| *n == "overlap_rule")
        .and_then(|&(_, v)| OverlapRule::from_value(v))
}

/// Implements `NAMED`, `named` and [`ParamValue`] for an option whose values have fixed names.
macro_rules! named_choices {
    ($t:ident { $($variant:ident => $name:literal),+ $(,)? }) => {
        impl $t {
            /// Every value with its name, as the Python API spells it.
            pub const NAMED: &'static [(&'static str, Self)] = &[$(($name, Self::$variant)),+];

            /// The value called `name`, if there is one.
            pub fn named(name: &str) -> Option<Self> {
                Self::NAMED.iter().find(|(n, _)| *n == name).map(|&(_, v)| v)
            }

            /// The name of this value.
            pub fn name(self) -> &'static str {
                match self {
                    $(Self::$variant => $name,)+
                }
            }
        }

        impl ParamValue for $t {
            fn to_value(self) -> Value<'static> {
                Value::Name(self.name())
            }
            fn from_value(value: Value<'_>) -> Option<Self> {
                match value {
                    Value::Name(name) => Self::named(name),
                    Value::Int(_) => None,
                }
            }
        }
    };
}

/// Stage 5 of the filter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OverlapRule {
    /// The paper's rule: columns with several vertical runs, widened by `overlap_radius`.
    Columns,
    /// Medial clearance: skeleton pixels with another branch's body within `clearance`.
    Clearance,
}

named_choices!(OverlapRule { Clearance => "clearance", Columns => "columns" });

/// Which junctions stage 6 boxes in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JunctionSource {
    /// `J`, the junctions of the skeleton (the paper).
    Skeleton,
    /// `J_p`, the junctions of the spur-pruned skeleton (medial clearance only).
    Pruned,
}

named_choices!(JunctionSource { Pruned => "pruned", Skeleton => "skeleton" });

impl FilterParams {
    /// Checks every value against its range in [`contract::PARAMS`], and that the pruned
    /// skeleton's junctions are asked for only under medial clearance.
    pub fn validate(&self) -> Result<()> {
        for ((name, value), param) in self.values().into_iter().zip(contract::PARAMS) {
            debug_assert_eq!(name, param.name);
            if !param.allows(value) {
                return Err(param.refuse(value));
            }
        }
        if self.overlap_rule == OverlapRule::Columns
            && self.junction_source != JunctionSource::Skeleton
        {
            // The pruned skeleton exists only under medial clearance.
            return Err(Error::InvalidParameter {
                name: "junction_source",
                value: format!("{:?}", self.junction_source.name()),
                allowed:
                    "\"skeleton\" when overlap_rule is \"columns\" (the pruned skeleton exists \
                          only under overlap_rule \"clearance\")"
                        .to_string(),
            });
        }
        Ok(())
    }
}

/// A statistic's value: a count or a ratio.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stat {
    Count(u64),
    Ratio(f64),
}

impl FilterStats {
    /// The statistics in the order of their names, [`contract::STAT_NAMES`].
    pub fn values(&self) -> [Stat; contract::STAT_NAMES.len()] {
        use Stat::{Count, Ratio};
        [
            Count(self.skeleton_length),
            Count(self.refined_length),
            Ratio(self.safe_ratio),
            Count(self.junction_pixels),
            Count(self.junction_count),
            Count(self.overlap_columns),
            Count(self.removed_overlap_area),
            Count(self.removed_area),
            Count(self.clearance_conflicts),
            Count(self.pruned_spurs),
        ]
    }

    /// The statistics with their names.
    pub fn named(&self) -> impl Iterator<Item = (&'static str, Stat)> {
        contract::STAT_NAMES.into_iter().zip(self.values())
    }
}

/// Summary numbers of one filtered mask (`docs/filter.md`, "Output").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterStats {
    pub skeleton_length: u64,
    pub refined_length: u64,
    pub safe_ratio: f64,
    pub junction_pixels: u64,
    pub junction_count: u64,
    pub overlap_columns: u64,
    pub removed_overlap_area: u64,
    pub removed_area: u64,
    /// Medial clearance: conflicted segment pixels (0 under the paper's rule).
    pub clearance_conflicts: u64,
    /// Medial clearance: spur pieces pruned (0 under the paper's rule).
    pub pruned_spurs: u64,
}

/// Wall-clock milliseconds of the filter's steps, grouped as the paper's Table 5 columns.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimings {
    /// Stages 1 and 2: opening and small-component removal.
    pub preprocess: f64,
    /// Stage 3: the skeleton.
    pub skeletonize: f64,
    /// Stage 4: the junction response.
    pub junction: f64,
    /// Stage 5: column runs and the overlap buffer (or medial clearance).
    pub overlap: f64,
    /// Stages 6 to 9: junction buffer, safe skeleton, spurs, refined mask.
    pub removal: f64,
    /// Statistics and the conversion of the layers to output arrays.
    pub output: f64,
}

/// A set of the filter's image layers, to return only what a caller uses: each returned layer
/// is a fresh full-size array, which a frame loop pays for on every frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layers(u8);

impl Layers {
    pub const NONE: Self = Self(0);
    pub const MASK_CLEAN: Self = Self(1);
    pub const SKELETON: Self = Self(1 << 1);
    pub const JUNCTIONS: Self = Self(1 << 2);
    pub const OVERLAP_BUFFER: Self = Self(1 << 3);
    pub const JUNCTION_BUFFER: Self = Self(1 << 4);
    pub const SKELETON_REFINED: Self = Self(1 << 5);
    pub const MASK_FILTERED: Self = Self(1 << 6);
    /// Not an image: one point per junction of stage 6 ([`FilterOutput::junction_points`]),
    /// only when asked for.
    pub const JUNCTION_POINTS: Self = Self(1 << 7);
    /// Every image layer (not [`Layers::JUNCTION_POINTS`], which must be asked for).
    pub const ALL: Self = Self(127);
    /// The layers the branch graph of a result reads (`FilterResult.branches()`).
    pub const BRANCHES: Self = Self(1 | 1 << 1 | 1 << 5);

    /// Every layer with its name, in pipeline order.
    pub const NAMED: [(&'static str, Self); 7] = [
        ("mask_clean", Self::MASK_CLEAN),
        ("skeleton", Self::SKELETON),
        ("junctions", Self::JUNCTIONS),
        ("overlap_buffer", Self::OVERLAP_BUFFER),
        ("junction_buffer", Self::JUNCTION_BUFFER),
        ("skeleton_refined", Self::SKELETON_REFINED),
        ("mask_filtered", Self::MASK_FILTERED),
    ];

    /// The layers that are not images, with their names.
    pub const OTHERS: [(&'static str, Self); 1] = [("junction_points", Self::JUNCTION_POINTS)];

    /// The layer called `name` ([`Layers::NAMED`] or [`Layers::OTHERS`]), if there is one.
    pub fn named(name: &str) -> Option<Self> {
        Self::NAMED
            .iter()
            .chain(&Self::OTHERS)
            .find(|(n, _)| *n == name)
            .map(|&(_, l)| l)
    }

    pub fn contains(self, other: Self) -> bool {
        self.0 & other.0 == other.0
    }
}

impl std::ops::BitOr for Layers {
    type Output = Self;
    fn bitor(self, other: Self) -> Self {
        Self(self.0 | other.0)
    }
}

impl StageTimings {
    /// The names of the timings, as the Python result's `timings` dict holds them.
    pub const NAMES: [&'static str; 6] = [
        "preprocess",
        "skeletonize",
        "junction",
        "overlap",
        "removal",
        "output",
    ];

    /// The timings with their names.
    pub fn named(&self) -> impl Iterator<Item = (&'static str, f64)> {
        let values = [
            self.preprocess,
            self.skeletonize,
            self.junction,
            self.overlap,
            self.removal,
            self.output,
        ];
        Self::NAMES.into_iter().zip(values)
    }
}

/// The filter's layers as `rows x cols` boolean images (those asked for), `N(x)` and statistics.
///
/// Each layer is the working image it was computed in, so its allocation is the padded
/// buffer's: `into_raw_vec_and_offset` gives a vector longer than `rows x cols`, whose tail
/// is `false`.
#[derive(Clone, Debug, PartialEq)]
pub struct FilterOutput {
    pub mask_clean: Option<Array2<bool>>,
    pub skeleton: Option<Array2<bool>>,
    pub junctions: Option<Array2<bool>>,
    pub overlap_buffer: Option<Array2<bool>>,
    pub junction_buffer: Option<Array2<bool>>,
    pub skeleton_refined: Option<Array2<bool>>,
    pub mask_filtered: Option<Array2<bool>>,
    pub column_runs: Array1<i32>,
    /// Under medial clearance, with the [`Layers::BRANCHES`] layers: the squared Euclidean
    /// distance from each `skeleton` pixel, in raster order, to the background of `mask_clean`
    /// (`docs/clearance.md`, step 3), from which the branch graph takes its widths.
    pub skeleton_squared: Option<Vec<u32>>,
    /// With [`Layers::JUNCTION_POINTS`]: one `[row, col]` per junction of those stage 6 boxes,
    /// where its branches meet (`docs/filter.md`, "Junction points"), sorted.
    pub junction_points: Option<Vec<[u32; 2]>>,
    pub stats: FilterStats,
    pub timings: StageTimings,
}

impl FilterOutput {
    /// Moves the layers present out, with their names, in the order of [`Layers::NAMED`].
    pub fn take_layers(&mut self) -> Vec<(&'static str, Array2<bool>)> {
        let layers = [
            &mut self.mask_clean,
            &mut self.skeleton,
            &mut self.junctions,
            &mut self.overlap_buffer,
            &mut self.junction_buffer,
            &mut self.skeleton_refined,
            &mut self.mask_filtered,
        ];
        Layers::NAMED
            .iter()
            .zip(layers)
            .filter_map(|(&(name, _), layer)| layer.take().map(|a| (name, a)))
            .collect()
    }
}

/// Runs the whole filter on a mask whose non-zero bytes are foreground; returns every layer.
///
/// # Examples
/// ```
/// use branchfilter::filter::{filter_mask, FilterParams};
/// // A lone vertical bar: no junction, no overlap, so everything survives.
/// let bar = ndarray::Array2::from_shape_fn((60, 40), |(y, x)| u8::from((5..55).contains(&y) && (18..23).contains(&x)));
/// let out = filter_mask(bar.view(), &FilterParams::default()).unwrap();
/// assert_eq!(out.stats.junction_count, 0);
/// assert_eq!(out.stats.safe_ratio, 1.0);
/// assert_eq!(out.mask_filtered, out.mask_clean);
/// ```
pub fn filter_mask(mask: ArrayView2<'_, u8>, params: &FilterParams) -> Result<FilterOutput> {
    filter_mask_layers(mask, params, Layers::ALL)
}

/// [`filter_mask`] returning only the image `layers` asked for (the statistics are always complete).
pub fn filter_mask_layers(
    mask: ArrayView2<'_, u8>,
    params: &FilterParams,
    layers: Layers,
) -> Result<FilterOutput> {
    filter_mask_hinted(mask, params, layers, None)
}

/// The hysteresis hint of [`filter_mask_hinted`] (`docs/temporal.md`): under medial clearance,
/// the skeleton pixels where `stable` is non-zero pass the clearance test at `D - relief`
/// (saturating at 0) instead of `D`.
#[derive(Clone, Copy, Debug)]
pub struct Hint<'a> {
    /// Where the previous frame was stable, moved to this frame; the mask's shape.
    pub stable: ArrayView2<'a, u8>,
    /// `delta`, px.
    pub relief: u32,
}

/// [`filter_mask_layers`] with an optional hysteresis [`Hint`] (ignored under the paper's
/// overlap columns).
pub fn filter_mask_hinted(
    mask: ArrayView2<'_, u8>,
    params: &FilterParams,
    layers: Layers,
    hint: Option<Hint<'_>>,
) -> Result<FilterOutput> {
    params.validate()?;
    if let Some(h) = hint.filter(|h| h.stable.dim() != mask.dim()) {
        return Err(Error::ShapeMismatch {
            name: "stable_hint",
            expected: mask.dim(),
            got: h.stable.dim(),
        });
    }
    let mut timings = StageTimings::default();
    let mut clock = Instant::now();
    let mut lap = |slot: &mut f64| {
        let now = Instant::now();
        *slot = (now - clock).as_secs_f64() * 1e3;
        clock = now;
    };
    let mask = BinaryImage::from_view(mask)?;
    let hint_image = match hint {
        Some(h) => Some((BinaryImage::from_view(h.stable)?, h.relief)),
        None => None,
    };
    let mask_clean = fill_small_holes(
        remove_small_components(open_cross(&mask), params.min_area),
        params.max_hole_area,
    );
    lap(&mut timings.preprocess);
    let mut skeleton = mask_clean.clone();
    thin_in_place(&mut skeleton, Method::Zhang, None);
    lap(&mut timings.skeletonize);
    let junction = junctions(&skeleton, params.junction_threshold);
    lap(&mut timings.junction);
    // The paper's column count is a statistic under either rule.
    let runs = column_runs(&mask_clean);
    let (overlap_count, columns) =
        overlap_columns(&runs, params.overlap_min_runs, params.overlap_radius);
    // Under the paper's rule the overlap columns leave both the skeleton and the mask; under
    // medial clearance B_clear leaves the skeleton and its inscribed disks the mask.
    let (overlap_buffer, clearance) = match params.overlap_rule {
        OverlapRule::Columns => (fill_columns(&mask_clean, &columns), None),
        OverlapRule::Clearance => {
            let rule = Rule {
                threshold: params.junction_threshold,
                clearance: params.clearance,
                spur_length: params.clearance_spur_length,
                clearance_width: params.clearance_width_percent,
                spur_width: params.spur_width_percent,
                fold: params.clearance_fold_percent,
                skeleton_squared: layers.contains(Layers::BRANCHES),
            };
            let relief = hint_image.as_ref().map(|(pixels, relief)| Relief {
                pixels,
                relief: *relief,
            });
            let (c, disks) =
                relieved_clearance(&mask_clean, &skeleton, &junction, &rule, relief.as_ref());
            (disks, Some(c))
        }
    };
    lap(&mut timings.overlap);
    // The junctions stage 6 boxes and the skeleton they lie on: `J_p` on `S_p`, or `J` on `S`.
    let (boxed_on, boxed) = match (&clearance, params.junction_source) {
        (Some(c), JunctionSource::Pruned) => (
            c.skeleton.as_ref().unwrap_or(&skeleton),
            c.junctions.as_ref().unwrap_or(&junction),
        ),
        _ => (&skeleton, &junction),
    };
    let merged = match &clearance {
        Some(c) if params.junction_merge_percent > 0 => Some(merge_junctions(
            boxed_on,
            boxed,
            &c.distances,
            params.junction_merge_percent,
        )),
        _ => None,
    };
    let boxed = merged.as_ref().unwrap_or(boxed);
    let junction_points = layers
        .contains(Layers::JUNCTION_POINTS)
        .then(|| match &clearance {
            Some(c) => junction_points(boxed_on, boxed, &c.distances),
            None => junction_points(boxed_on, boxed, &ColumnDistances::new(&mask_clean)),
        });
    let junction_buffer = match &clearance {
        Some(c) if params.junction_width_percent > 0 => width_boxes(
            boxed,
            &c.distances,
            params.junction_box,
            params.junction_width_percent,
        ),
        _ => dilate_box(boxed, params.junction_box),
    };

    let mask_unsafe = overlap_buffer.or(&junction_buffer);
    let clearance_unsafe = clearance.as_ref().map(|c| {
        let mut unsafe_pixels = junction_buffer.clone();
        for &p in &c.buffer {
            unsafe_pixels.data[p] = 1;
        }
        unsafe_pixels
    });
    let skeleton_unsafe = clearance_unsafe.as_ref().unwrap_or(&mask_unsafe);
    let skeleton_refined = keep_large(
        label8_excluding(&skeleton, skeleton_unsafe),
        &skeleton,
        params.min_spur_area,
    );
    let mask_filtered = components_touching(
        label8_excluding(&mask_clean, &mask_unsafe),
        &mask_clean,
        &skeleton_refined,
    );
    lap(&mut timings.removal);

    let skeleton_length = skeleton.count();
    let refined_length = skeleton_refined.count();
    let stats = FilterStats {
        skeleton_length,
        refined_length,
        safe_ratio: if skeleton_length == 0 {
            0.0
        } else {
            refined_length as f64 / skeleton_length as f64
        },
        junction_pixels: junction.count(),
        junction_count: label8(&junction).count() as u64,
        overlap_columns: overlap_count,
        removed_overlap_area: mask_clean.count_and(&overlap_buffer),
        removed_area: mask_clean.count() - mask_filtered.count(),
        clearance_conflicts: clearance.as_ref().map_or(0, |c| c.conflicts),
        pruned_spurs: clearance.as_ref().map_or(0, |c| c.pruned_spurs),
    };
    // The layers asked for become the output arrays in place, one layer per worker.
    let images = [
        mask_clean,
        skeleton,
        junction,
        overlap_buffer,
        junction_buffer,
        skeleton_refined,
        mask_filtered,
    ];
    let wanted: Vec<(usize, BinaryImage)> = images
        .into_iter()
        .enumerate()
        .filter(|&(i, _)| layers.contains(Layers::NAMED[i].1))
        .collect();
    let mut arrays: [Option<Array2<bool>>; 7] = Default::default();
    for (i, array) in parallel::map(wanted, |(i, image)| (i, image.into_array())) {
        arrays[i] = Some(array);
    }
    let [mask_clean, skeleton, junctions, overlap_buffer, junction_buffer, skeleton_refined, mask_filtered] =
        arrays;
    let mut output = FilterOutput {
        mask_clean,
        skeleton,
        junctions,
        overlap_buffer,
        junction_buffer,
        skeleton_refined,
        mask_filtered,
        column_runs: Array1::from(runs),
        skeleton_squared: clearance.and_then(|c| c.skeleton_squared),
        junction_points,
        stats,
        timings,
    };
    lap(&mut output.timings.output);
    Ok(output)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::{parse, render, BinaryImage};

    fn run(art: &str, params: FilterParams) -> FilterOutput {
        let img = parse(art);
        filter_mask(img_view(&img).view(), &params).unwrap()
    }

    fn img_view(img: &BinaryImage) -> Array2<u8> {
        img.clone().into_array().mapv(u8::from)
    }

    fn art(a: &Array2<bool>) -> String {
        let img = BinaryImage::from_view(a.mapv(u8::from).view()).unwrap();
        render(&img)
    }

    const SMALL: FilterParams = FilterParams {
        min_area: 3,
        max_hole_area: 0,
        junction_threshold: 13,
        overlap_min_runs: 2,
        overlap_radius: 1,
        junction_box: 3,
        min_spur_area: 2,
        overlap_rule: OverlapRule::Columns,
        clearance: 30,
        clearance_spur_length: 20,
        junction_source: JunctionSource::Skeleton,
        clearance_width_percent: 0,
        junction_width_percent: 0,
        spur_width_percent: 0,
        junction_merge_percent: 0,
        clearance_fold_percent: 0,
    };

    #[test]
    fn a_fork_loses_its_junction_and_keeps_its_arms() {
        let fork = "
            ..............................
            .###......................###.
            ..###....................###..
            ...###..................###...
            ....###................###....
            .....###..............###.....
            ......###............###......
            .......###..........###.......
            ........###........###........
            .........###......###.........
            ..........###....###..........
            ...........###..###...........
            ............######............
            .............####.............
            .............####.............
            .............####.............
            .............####.............
            .............####.............
            .............####.............
            .............####.............
            ..............................";
        let params = FilterParams {
            overlap_min_runs: 3,
            min_spur_area: 1,
            ..SMALL
        };
        let out = run(fork, params);
        assert_eq!(out.stats.junction_count, 1);
        assert!(out.stats.junction_pixels >= 1);
        assert_eq!(out.stats.overlap_columns, 0);
        assert!(
            out.stats.refined_length > 0 && out.stats.refined_length < out.stats.skeleton_length
        );
        // The box around the junction cuts the fork into three pieces of mask.
        let filtered = out.mask_filtered.unwrap().mapv(u8::from);
        assert_eq!(
            label8(&BinaryImage::from_view(filtered.view()).unwrap()).count(),
            3
        );
        let (refined, skeleton) = (out.skeleton_refined.unwrap(), out.skeleton.unwrap());
        assert!(refined.iter().zip(&skeleton).all(|(&r, &s)| !r || s));
    }

    #[test]
    fn two_stacked_bars_are_an_overlap() {
        let stacked = "
            ..........
            .########.
            .########.
            .########.
            ..........
            .########.
            .########.
            .########.
            ..........";
        let out = run(
            stacked,
            FilterParams {
                min_area: 0,
                ..SMALL
            },
        );
        assert_eq!(out.column_runs.to_vec(), vec![0, 2, 2, 2, 2, 2, 2, 2, 2, 0]);
        assert_eq!(out.stats.overlap_columns, 8);
        assert_eq!(
            art(out.overlap_buffer.as_ref().unwrap()),
            "##########\n".repeat(9).trim_end()
        );
        assert_eq!(out.stats.refined_length, 0);
        assert_eq!(
            out.stats.removed_area,
            out.mask_clean.unwrap().iter().filter(|&&v| v).count() as u64
        );
        assert_eq!(out.stats.safe_ratio, 0.0);
    }

    #[test]
    fn empty_mask_gives_empty_layers() {
        let out = run(".....\n.....", FilterParams::default());
        assert_eq!(out.stats.skeleton_length, 0);
        assert_eq!(out.stats.safe_ratio, 0.0);
        assert!(!out.mask_filtered.unwrap().iter().any(|&v| v));
    }

    #[test]
    fn a_hint_of_another_shape_is_refused_and_no_relief_changes_nothing() {
        let img = parse("......\n.####.\n.####.\n.####.\n......");
        let mask = img_view(&img);
        let params = FilterParams::default();
        let small = Array2::<u8>::ones((2, 2));
        let wrong = Hint {
            stable: small.view(),
            relief: 4,
        };
        let refused = filter_mask_hinted(mask.view(), &params, Layers::ALL, Some(wrong));
        assert!(matches!(refused, Err(Error::ShapeMismatch { .. })));
        let everywhere = Array2::<u8>::ones(mask.dim());
        let none = Hint {
            stable: everywhere.view(),
            relief: 0,
        };
        let hinted = filter_mask_hinted(mask.view(), &params, Layers::ALL, Some(none)).unwrap();
        let plain = filter_mask(mask.view(), &params).unwrap();
        assert_eq!(hinted.mask_filtered, plain.mask_filtered);
        assert_eq!(hinted.stats, plain.stats);
    }

    #[test]
    fn only_the_layers_asked_for_are_returned() {
        let img = parse("......\n.####.\n.####.\n.####.\n......");
        let mask = img_view(&img);
        let params = FilterParams {
            min_area: 0,
            ..SMALL
        };
        let wanted = Layers::SKELETON | Layers::MASK_FILTERED;
        let some = filter_mask_layers(mask.view(), &params, wanted).unwrap();
        let all = filter_mask(mask.view(), &params).unwrap();
        assert_eq!(some.skeleton, all.skeleton);
        assert_eq!(some.mask_filtered, all.mask_filtered);
        assert!(some.mask_clean.is_none() && some.junction_buffer.is_none());
        assert_eq!(some.stats, all.stats);
        assert_eq!(Layers::named("junctions"), Some(Layers::JUNCTIONS));
        assert_eq!(Layers::named("nope"), None);
    }

    #[test]
    fn the_fields_are_the_contracts_parameters() {
        let names: Vec<_> = FilterParams::default()
            .values()
            .iter()
            .map(|v| v.0)
            .collect();
        let table: Vec<_> = contract::PARAMS.iter().map(|p| p.name).collect();
        assert_eq!(names, table);
        for (option, named) in [
            (
                "overlap_rule",
                OverlapRule::NAMED.iter().map(|n| n.0).collect::<Vec<_>>(),
            ),
            (
                "junction_source",
                JunctionSource::NAMED.iter().map(|n| n.0).collect(),
            ),
        ] {
            let contract::Kind::Choice(choices) = contract::param(option).unwrap().kind else {
                panic!("{option} is a choice");
            };
            assert!(named.iter().all(|n| choices.contains(n)), "{option}");
        }
    }

    #[test]
    fn presets_come_from_the_contract() {
        let paper = FilterParams::paper();
        assert_eq!(
            paper,
            FilterParams::from_values(
                "default",
                contract::preset("paper").unwrap().iter().copied()
            )
            .unwrap()
        );
        assert_eq!(
            (
                paper.overlap_rule,
                paper.junction_source,
                paper.min_area,
                paper.junction_box
            ),
            (OverlapRule::Columns, JunctionSource::Skeleton, 150, 30)
        );
        let default = FilterParams::default();
        assert_eq!(
            (
                default.overlap_rule,
                default.junction_source,
                default.clearance
            ),
            (OverlapRule::Clearance, JunctionSource::Pruned, 30)
        );
        assert_eq!(
            default,
            FilterParams {
                overlap_rule: OverlapRule::Clearance,
                junction_source: JunctionSource::Pruned,
                clearance_fold_percent: 150,
                ..paper
            }
        );
        // "auto" follows the overlap rule; explicit values override the preset.
        let columns = [("overlap_rule", Value::Name("columns"))];
        assert_eq!(
            FilterParams::from_values("default", columns)
                .unwrap()
                .junction_source,
            JunctionSource::Skeleton
        );
        let box31 = FilterParams::from_values("paper", [("junction_box", Value::Int(31))]).unwrap();
        assert_eq!(
            box31,
            FilterParams {
                junction_box: 31,
                ..paper
            }
        );
    }

    #[test]
    fn named_values_are_checked() {
        let err = |preset: &str, values: &[(&str, Value<'_>)]| {
            FilterParams::from_values(preset, values.iter().copied())
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            err("nope", &[]),
            r#"preset must be one of ["default", "paper"], got "nope""#
        );
        assert!(err("default", &[("nope", Value::Int(1))])
            .starts_with("unknown filter parameter nope; the parameters are min_area, "));
        assert_eq!(
            err("default", &[("junction_threshold", Value::Int(19))]),
            "junction_threshold must be an integer in 9..=18, got 19"
        );
        assert_eq!(
            err("default", &[("min_area", Value::Name("x"))]),
            "min_area must be an integer in 0..=2147483647, got \"x\""
        );
        assert_eq!(
            err("default", &[("overlap_rule", Value::Name("Columns"))]),
            r#"overlap_rule must be one of ["clearance", "columns"], got "Columns""#
        );
        assert!(err("paper", &[("junction_source", Value::Name("pruned"))])
            .starts_with("junction_source must be"));
    }

    #[test]
    fn invalid_parameters_are_rejected() {
        let mask = Array2::<u8>::zeros((4, 4));
        for params in [
            FilterParams {
                junction_threshold: 8,
                ..Default::default()
            },
            FilterParams {
                junction_threshold: 19,
                ..Default::default()
            },
            FilterParams {
                overlap_min_runs: 0,
                ..Default::default()
            },
            FilterParams {
                junction_box: 0,
                ..Default::default()
            },
            FilterParams {
                min_area: u32::MAX,
                ..Default::default()
            },
            FilterParams {
                max_hole_area: u32::MAX,
                ..Default::default()
            },
            FilterParams {
                clearance: 65536,
                ..Default::default()
            },
            FilterParams {
                clearance_spur_length: u32::MAX,
                ..Default::default()
            },
            FilterParams {
                clearance_width_percent: 1001,
                ..Default::default()
            },
            FilterParams {
                junction_width_percent: 1001,
                ..Default::default()
            },
            FilterParams {
                spur_width_percent: 1001,
                ..Default::default()
            },
            FilterParams {
                junction_merge_percent: 1001,
                ..Default::default()
            },
            FilterParams {
                clearance_fold_percent: 1001,
                ..Default::default()
            },
            FilterParams {
                junction_source: JunctionSource::Pruned,
                ..FilterParams::paper()
            },
        ] {
            assert!(matches!(
                filter_mask(mask.view(), &params),
                Err(Error::InvalidParameter { .. })
            ));
        }
    }
}
