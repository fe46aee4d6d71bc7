//! The traffic context of a discretionary lane-change decision (`docs/decision-space.md`).
//!
//! [`FEATURES`] is the single table of features: their JSON names, units, the paper's level
//! ranges used for normalisation, the accepted bounds and the quantum used to group contexts
//! for the consistency ratio. A [`Context`] can only be built from values that pass it.

use serde::{Deserialize, Serialize};

/// Number of features in a context; the width of the policy network's input.
pub const N_FEATURES: usize = 3;

/// One feature of the context.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// JSON field name.
    pub name: &'static str,
    /// Unit, for documentation and error messages.
    pub unit: &'static str,
    /// What the feature measures.
    pub description: &'static str,
    /// Lowest of the paper's levels: normalises to 0.
    pub level_lo: f64,
    /// Highest of the paper's levels: normalises to 1.
    pub level_hi: f64,
    /// Largest accepted value (the smallest is 0 for every feature).
    pub accepted_max: f64,
    /// Step of the grid that contexts are rounded to when grouping trials.
    pub quantum: f64,
    /// The paper's levels (TABLE II), the grid of its experiment.
    pub levels: &'static [f64],
}

/// The features in input order of the network.
pub const FEATURES: [Feature; N_FEATURES] = [
    Feature {
        name: "front_gap_m",
        unit: "m",
        description: "gap from the preceding car #1 to the user car",
        level_lo: 40.0,
        level_hi: 80.0,
        accepted_max: 1000.0,
        quantum: 10.0,
        levels: &[40.0, 50.0, 60.0, 70.0, 80.0],
    },
    Feature {
        name: "rear_gap_m",
        unit: "m",
        description: "gap from the user car to car #2 behind in the adjacent lane",
        level_lo: 10.0,
        level_hi: 60.0,
        accepted_max: 1000.0,
        quantum: 10.0,
        levels: &[10.0, 20.0, 30.0, 40.0, 50.0, 60.0],
    },
    Feature {
        name: "rear_speed_kph",
        unit: "km/h",
        description: "speed of car #2",
        level_lo: 80.0,
        level_hi: 100.0,
        accepted_max: 400.0,
        quantum: 10.0,
        levels: &[80.0, 90.0, 100.0],
    },
];

/// Why a feature value was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureError {
    /// NaN or an infinity.
    #[error("{field} must be a finite number, got {value}")]
    NotFinite {
        /// JSON name of the feature.
        field: &'static str,
        /// The refused value.
        value: f64,
    },
    /// Outside the accepted bounds.
    #[error("{field} must be between 0 and {max}, got {value}")]
    OutOfRange {
        /// JSON name of the feature.
        field: &'static str,
        /// Largest accepted value.
        max: f64,
        /// The refused value.
        value: f64,
    },
}

impl FeatureError {
    /// JSON name of the feature the error is about.
    pub fn field(&self) -> &'static str {
        match self {
            Self::NotFinite { field, .. } | Self::OutOfRange { field, .. } => field,
        }
    }
}

/// A valid traffic context: every feature finite and within its accepted bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Context {
    values: [f64; N_FEATURES],
}

impl Context {
    /// Checks raw values given in [`FEATURES`] order; reports every bad feature.
    pub fn new(values: [f64; N_FEATURES]) -> Result<Self, Vec<FeatureError>> {
        let errors: Vec<FeatureError> = FEATURES
            .iter()
            .zip(values)
            .filter_map(|(feature, value)| check(feature, value).err())
            .collect();
        if errors.is_empty() {
            // -0 is 0: one number, one stored value, one fingerprint.
            Ok(Self {
                values: values.map(|v| v + 0.0),
            })
        } else {
            Err(errors)
        }
    }

    /// Raw values in [`FEATURES`] order.
    pub fn values(&self) -> [f64; N_FEATURES] {
        self.values
    }

    /// Network input: x̃ = (x − lo) / (hi − lo) per feature, the paper's levels mapping to [0, 1].
    pub fn normalised(&self) -> [f64; N_FEATURES] {
        let mut out = [0.0; N_FEATURES];
        for ((o, v), f) in out.iter_mut().zip(self.values).zip(&FEATURES) {
            *o = (v - f.level_lo) / (f.level_hi - f.level_lo);
        }
        out
    }

    /// The grid cell used to group trials: each feature rounded half up to a multiple of its
    /// quantum, without clamping (45 → 50, 44.9 → 40, 5 → 10, 900 → 900), as integer multiples.
    pub fn cell(&self) -> [i64; N_FEATURES] {
        let mut out = [0; N_FEATURES];
        for ((o, v), f) in out.iter_mut().zip(self.values).zip(&FEATURES) {
            // Values are at most 1000 and the quantum is 10, so the cast cannot overflow.
            *o = (v / f.quantum + 0.5).floor() as i64;
        }
        out
    }
}

fn check(feature: &Feature, value: f64) -> Result<(), FeatureError> {
    if !value.is_finite() {
        return Err(FeatureError::NotFinite {
            field: feature.name,
            value,
        });
    }
    if !(0.0..=feature.accepted_max).contains(&value) {
        return Err(FeatureError::OutOfRange {
            field: feature.name,
            max: feature.accepted_max,
            value,
        });
    }
    Ok(())
}

impl Serialize for Context {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let mut out = serializer.serialize_struct("Context", N_FEATURES)?;
        for (f, value) in FEATURES.iter().zip(self.values) {
            out.serialize_field(f.name, &value)?;
        }
        out.end()
    }
}

/// A key of a context object: the index of its feature in [`FEATURES`].
struct FeatureKey(usize);

impl<'de> Deserialize<'de> for FeatureKey {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Key;
        impl serde::de::Visitor<'_> for Key {
            type Value = FeatureKey;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a feature name")
            }
            fn visit_str<E: serde::de::Error>(self, key: &str) -> Result<FeatureKey, E> {
                FEATURES
                    .iter()
                    .position(|f| f.name == key)
                    .map(FeatureKey)
                    .ok_or_else(|| E::unknown_field(key, &FEATURE_NAMES))
            }
        }
        deserializer.deserialize_identifier(Key)
    }
}

const FEATURE_NAMES: [&str; N_FEATURES] = [FEATURES[0].name, FEATURES[1].name, FEATURES[2].name];

/// A context is a JSON object with every feature once and nothing else (not an array, which
/// a derived struct would also take), each value checked as [`Context::new`] checks it.
impl<'de> Deserialize<'de> for Context {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Object;
        impl<'de> serde::de::Visitor<'de> for Object {
            type Value = Context;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a context object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<Context, A::Error> {
                use serde::de::Error;
                let mut values = [None; N_FEATURES];
                while let Some(FeatureKey(i)) = map.next_key()? {
                    if values[i].is_some() {
                        return Err(A::Error::duplicate_field(FEATURES[i].name));
                    }
                    values[i] = Some(map.next_value::<f64>()?);
                }
                let mut complete = [0.0; N_FEATURES];
                for ((slot, value), f) in complete.iter_mut().zip(values).zip(&FEATURES) {
                    *slot = value.ok_or_else(|| A::Error::missing_field(f.name))?;
                }
                Context::new(complete).map_err(|errors| {
                    let text: Vec<String> = errors.iter().map(ToString::to_string).collect();
                    A::Error::custom(text.join("; "))
                })
            }
        }
        deserializer.deserialize_map(Object)
    }
}

/// Every context of the paper's grid (TABLE II): 5 × 6 × 3 = 90.
pub fn paper_grid() -> Vec<Context> {
    let [f, r, s] = [FEATURES[0].levels, FEATURES[1].levels, FEATURES[2].levels];
    let mut grid = Vec::with_capacity(f.len() * r.len() * s.len());
    for &front in f {
        for &rear in r {
            for &speed in s {
                grid.extend(Context::new([front, rear, speed]).ok());
            }
        }
    }
    grid
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_non_finite_and_out_of_range_values_naming_each_field() {
        let errors = Context::new([f64::NAN, -3.0, 401.0]).unwrap_err();
        assert_eq!(errors.len(), 3);
        assert_eq!(errors[0].field(), "front_gap_m");
        assert_eq!(
            errors[1].to_string(),
            "rear_gap_m must be between 0 and 1000, got -3"
        );
        assert_eq!(errors[2].field(), "rear_speed_kph");
        assert!(Context::new([f64::INFINITY, 0.0, 0.0]).is_err());
    }

    #[test]
    fn accepts_the_bounds_inclusive() {
        assert!(Context::new([0.0, 0.0, 0.0]).is_ok());
        assert!(Context::new([1000.0, 1000.0, 400.0]).is_ok());
    }

    #[test]
    fn normalises_the_paper_range_ends_to_zero_and_one() {
        let lo = Context::new([40.0, 10.0, 80.0]).unwrap().normalised();
        let hi = Context::new([80.0, 60.0, 100.0]).unwrap().normalised();
        assert_eq!(lo, [0.0, 0.0, 0.0]);
        assert_eq!(hi, [1.0, 1.0, 1.0]);
    }

    #[test]
    fn cells_round_half_up_without_clamping() {
        let c = Context::new([45.0, 44.9, 5.0]).unwrap().cell();
        assert_eq!(c, [5, 4, 1]);
        let c = Context::new([900.0, 0.0, 4.9]).unwrap().cell();
        assert_eq!(c, [90, 0, 0]);
    }

    #[test]
    fn json_round_trips_and_rejects_unknown_or_bad_fields() {
        let c = Context::new([55.5, 20.0, 90.0]).unwrap();
        let text = serde_json::to_string(&c).unwrap();
        assert_eq!(
            text,
            r#"{"front_gap_m":55.5,"rear_gap_m":20.0,"rear_speed_kph":90.0}"#
        );
        assert_eq!(serde_json::from_str::<Context>(&text).unwrap(), c);
        let unknown = r#"{"front_gap_m":1,"rear_gap_m":2,"rear_speed_kph":3,"x":1}"#;
        assert!(serde_json::from_str::<Context>(unknown).is_err());
        let bad = r#"{"front_gap_m":1,"rear_gap_m":2000,"rear_speed_kph":3}"#;
        assert!(serde_json::from_str::<Context>(bad).is_err());
    }

    #[test]
    fn the_paper_grid_has_ninety_distinct_cells() {
        let grid = paper_grid();
        assert_eq!(grid.len(), 90);
        let cells: std::collections::HashSet<_> = grid.iter().map(Context::cell).collect();
        assert_eq!(cells.len(), 90);
    }
}
