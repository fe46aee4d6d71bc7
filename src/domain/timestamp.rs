//! RFC 3339 UTC timestamps, as every API field and stored row carries them.

use std::fmt;

use serde::{Serialize, Serializer};
use time::format_description::well_known::Rfc3339;
use time::{OffsetDateTime, UtcOffset};

/// A point in time, always in UTC, formatted as RFC 3339 with millisecond precision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Timestamp(OffsetDateTime);

impl Timestamp {
    /// Now, truncated to milliseconds so that it round-trips through its text form.
    pub fn now() -> Self {
        Self::from_unix_ms(Self::unix_ms_now())
    }

    /// Milliseconds since the Unix epoch, now.
    pub fn unix_ms_now() -> i64 {
        (OffsetDateTime::now_utc().unix_timestamp_nanos() / 1_000_000) as i64
    }

    /// From milliseconds since the Unix epoch (clamped to the representable range).
    pub fn from_unix_ms(ms: i64) -> Self {
        let nanos = i128::from(ms) * 1_000_000;
        Self(OffsetDateTime::from_unix_timestamp_nanos(nanos).unwrap_or(OffsetDateTime::UNIX_EPOCH))
    }

    /// Milliseconds since the Unix epoch.
    pub fn unix_ms(&self) -> i64 {
        (self.0.unix_timestamp_nanos() / 1_000_000) as i64
    }

    /// Parses RFC 3339 with any offset and converts to UTC, keeping millisecond precision.
    pub fn parse(text: &str) -> Result<Self, String> {
        let parsed = OffsetDateTime::parse(text, &Rfc3339)
            .map_err(|e| format!("must be an RFC 3339 timestamp ({e}), got {text:?}"))?;
        let utc = parsed.to_offset(UtcOffset::UTC);
        let ms = (utc.unix_timestamp_nanos() / 1_000_000) as i64;
        Ok(Self::from_unix_ms(ms))
    }

    /// RFC 3339 in UTC with a `Z` suffix and milliseconds: `2026-12-13T20:25:24.123Z`.
    pub fn to_rfc3339(&self) -> String {
        let t = self.0;
        format!(
            "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
            t.year(),
            u8::from(t.month()),
            t.day(),
            t.hour(),
            t.minute(),
            t.second(),
            t.millisecond()
        )
    }
}

impl fmt::Display for Timestamp {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.to_rfc3339())
    }
}

impl Serialize for Timestamp {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.to_rfc3339())
    }
}

impl<'de> serde::Deserialize<'de> for Timestamp {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        Timestamp::parse(&text).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_any_offset_into_utc_and_round_trips() {
        let t = Timestamp::parse("2026-12-13T21:25:24.5+01:00").unwrap();
        assert_eq!(t.to_rfc3339(), "2026-12-13T20:25:24.500Z");
        assert_eq!(Timestamp::parse(&t.to_rfc3339()).unwrap(), t);
        assert!(Timestamp::parse("yesterday").is_err());
        assert!(Timestamp::parse("2026-13-01T00:00:00Z").is_err());
        let now = Timestamp::now();
        assert_eq!(Timestamp::from_unix_ms(now.unix_ms()), now);
    }
}
