//! JSON integers as JSON Schema (and so openapi.yaml) reads them: any number
//! without a fractional part, so `3.0` is 3; serde alone takes only `3`.

use serde::de::{Deserializer, Error, Unexpected};
use serde::Deserialize;

/// A whole number that fits `T`: `#[serde(deserialize_with = "crate::whole::number")]`.
pub fn number<'de, D, T>(deserializer: D) -> Result<T, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<i128>,
{
    let n = serde_json::Number::deserialize(deserializer)?;
    let whole = match (n.as_i64(), n.as_u64(), n.as_f64()) {
        (Some(i), _, _) => Some(i128::from(i)),
        (_, Some(u), _) => Some(i128::from(u)),
        // The cast saturates: a float beyond i128 is beyond every `T` too.
        (_, _, Some(f)) if f.fract() == 0.0 => Some(f as i128),
        _ => None,
    };
    whole.and_then(|w| T::try_from(w).ok()).ok_or_else(|| {
        let expected = format!("a whole number that fits {}", std::any::type_name::<T>());
        D::Error::invalid_value(
            Unexpected::Other(&format!("number {n}")),
            &expected.as_str(),
        )
    })
}

/// An optional [`number`]; absent or null is `None`:
/// `#[serde(default, deserialize_with = "crate::whole::option")]`.
pub fn option<'de, D, T>(deserializer: D) -> Result<Option<T>, D::Error>
where
    D: Deserializer<'de>,
    T: TryFrom<i128>,
{
    #[derive(Deserialize)]
    #[serde(bound = "T: TryFrom<i128>")]
    struct Whole<T>(#[serde(deserialize_with = "number")] T);
    Ok(Option::<Whole<T>>::deserialize(deserializer)?.map(|w| w.0))
}

#[cfg(test)]
mod tests {
    use serde::Deserialize;

    #[derive(Debug, Deserialize)]
    struct Counts {
        #[serde(deserialize_with = "super::number")]
        small: u32,
        #[serde(default, deserialize_with = "super::option")]
        big: Option<i64>,
    }

    fn read(text: &str) -> Result<(u32, Option<i64>), String> {
        serde_json::from_str::<Counts>(text)
            .map(|c| (c.small, c.big))
            .map_err(|e| e.to_string())
    }

    #[test]
    fn whole_numbers_in_range_are_read_however_they_are_written() {
        assert_eq!(read(r#"{"small": 3}"#), Ok((3, None)));
        assert_eq!(read(r#"{"small": 3.0, "big": -2e3}"#), Ok((3, Some(-2000))));
        assert_eq!(
            read(r#"{"small": 4294967295, "big": null}"#),
            Ok((u32::MAX, None))
        );
        assert_eq!(
            read(r#"{"small": 0, "big": 9223372036854775807}"#),
            Ok((0, Some(i64::MAX)))
        );
    }

    #[test]
    fn fractions_and_numbers_out_of_range_are_refused() {
        for text in [
            r#"{"small": 3.5}"#,
            r#"{"small": -1}"#,
            r#"{"small": 4294967296}"#,
            r#"{"small": 1e300}"#,
            r#"{"small": 0, "big": 9223372036854775808}"#,
            r#"{"small": "3"}"#,
        ] {
            assert!(read(text).is_err(), "{text}");
        }
        let message = read(r#"{"small": 3.5}"#).unwrap_err();
        assert!(
            message.contains("number 3.5, expected a whole number that fits u32"),
            "{message}"
        );
    }
}
