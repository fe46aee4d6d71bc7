//! OpenAPI schemas of the domain types, built from the same tables their parsers use, so the
//! document cannot drift from what the server accepts.

use utoipa::openapi::schema::{
    AdditionalProperties, KnownFormat, ObjectBuilder, Schema, SchemaFormat, Type,
};
use utoipa::openapi::{RefOr, schema::SchemaType};
use utoipa::{PartialSchema, ToSchema};

use super::action::{Action, Reward};
use super::context::{Context, FEATURES};
use super::ids::MAX_ID_LEN;
use super::timestamp::Timestamp;

/// One user or event id, unanchored: characters of `[A-Za-z0-9._:-]`, not all of them dots
/// (what [`super::ids`] accepts but its length, which the schemas give as min and max
/// length, and lists do not bound).
macro_rules! id_regex {
    () => {
        "[A-Za-z0-9._:-]*[A-Za-z0-9_:-][A-Za-z0-9._:-]*"
    };
}

/// One user or event id, unanchored, without its length bound.
pub const ID_REGEX: &str = id_regex!();
/// The pattern of user and event ids (with `minLength` 1 and `maxLength` 128).
pub const ID_PATTERN: &str = concat!("^", id_regex!(), "$");
/// The pattern of a comma-separated list of 1 to 200 ids.
pub const ID_LIST_PATTERN: &str = concat!("^", id_regex!(), "(,", id_regex!(), "){0,199}$");

impl PartialSchema for Context {
    fn schema() -> RefOr<Schema> {
        let mut object = ObjectBuilder::new()
            .schema_type(Type::Object)
            .description(Some("A traffic context; every field is required."))
            .additional_properties(Some(AdditionalProperties::FreeForm(false)));
        for f in &FEATURES {
            let field = ObjectBuilder::new()
                .schema_type(Type::Number)
                .minimum(Some(0.0))
                .maximum(Some(f.accepted_max))
                .description(Some(format!(
                    "{} ({}); the paper's levels span {} to {}",
                    f.description, f.unit, f.level_lo, f.level_hi
                )));
            object = object.property(f.name, field).required(f.name);
        }
        RefOr::T(Schema::Object(object.build()))
    }
}
impl ToSchema for Context {}

impl PartialSchema for Action {
    fn schema() -> RefOr<Schema> {
        let object = ObjectBuilder::new()
            .schema_type(Type::String)
            .enum_values(Some(Action::ALL.map(Action::as_str)))
            .description(Some("`lane_change` (a = 0) or `lane_keep` (a = 1)."));
        RefOr::T(Schema::Object(object.build()))
    }
}
impl ToSchema for Action {}

impl PartialSchema for Reward {
    fn schema() -> RefOr<Schema> {
        let object = ObjectBuilder::new()
            .schema_type(Type::Integer)
            .enum_values(Some([1, -1]))
            .description(Some(
                "`1`: the user agrees with the action; `-1`: disagrees.",
            ));
        RefOr::T(Schema::Object(object.build()))
    }
}
impl ToSchema for Reward {}

impl PartialSchema for Timestamp {
    fn schema() -> RefOr<Schema> {
        let object = ObjectBuilder::new()
            .schema_type(Type::String)
            .format(Some(SchemaFormat::KnownFormat(KnownFormat::DateTime)))
            .description(Some("RFC 3339 timestamp, UTC."));
        RefOr::T(Schema::Object(object.build()))
    }
}
impl ToSchema for Timestamp {}

impl PartialSchema for super::ids::UserId {
    fn schema() -> RefOr<Schema> {
        RefOr::T(Schema::Object(id_schema("A user id.").build()))
    }
}
impl ToSchema for super::ids::UserId {}

impl PartialSchema for super::ids::EventId {
    fn schema() -> RefOr<Schema> {
        RefOr::T(Schema::Object(
            id_schema("An event id, unique per user.").build(),
        ))
    }
}
impl ToSchema for super::ids::EventId {}

/// Schema of a comma-separated list of user ids (`?users=` of the evaluation).
pub fn user_list_schema() -> ObjectBuilder {
    ObjectBuilder::new()
        .schema_type(SchemaType::Type(Type::String))
        .pattern(Some(ID_LIST_PATTERN))
        .description(Some(
            "Comma-separated user ids, at most 200; by default the first 200 users with demonstrations",
        ))
}

/// Schema of a user or event id string.
pub fn id_schema(description: &str) -> ObjectBuilder {
    ObjectBuilder::new()
        .schema_type(SchemaType::Type(Type::String))
        .min_length(Some(1))
        .max_length(Some(MAX_ID_LEN))
        .pattern(Some(ID_PATTERN))
        .description(Some(description))
}
