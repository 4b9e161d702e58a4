//! Typed, strict query strings: [`Query<T>`] deserialises a request's query into a
//! `#[serde(deny_unknown_fields)]` struct, and unknown, repeated, missing or empty parameters
//! and values that are not whole numbers are rejected with a message that names the parameter
//! and says why. Limits are checked by the handlers with [`check_range`]; `state=` lists by
//! [`StateParam`].

use crate::error::ApiError;
use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use serde::de::{self, DeserializeOwned, Visitor};
use std::borrow::Cow;

/// The most numbers one `state` may hold.
pub const MAX_STATE_VALUES: usize = 4096;

/// The query string as `T` (a struct with `#[serde(deny_unknown_fields)]`; `Option` fields are
/// optional parameters, the rest required). axum's own `Query` goes through serde_urlencoded,
/// whose errors do not name the parameter ("invalid digit found in string"); this one feeds the
/// same decoded pairs (`form_urlencoded`) to serde with [`QueryError`], whose messages do.
/// Values borrow from the URI unless they needed percent-decoding (`/explain` is a hot path).
pub struct Query<T>(pub T);

impl<T, S> FromRequestParts<S> for Query<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, ApiError> {
        from_query(parts.uri.query()).map(Query)
    }
}

/// The query of a route that takes no parameters: any parameter is unknown.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoParams {}

/// Deserialises `query` (without the `?`) into `T`.
pub fn from_query<T: DeserializeOwned>(query: Option<&str>) -> Result<T, ApiError> {
    let pairs = form_urlencoded::parse(query.unwrap_or("").as_bytes())
        .map(|(name, raw)| (name.clone(), Value { name, raw }));
    T::deserialize(de::value::MapDeserializer::<_, QueryError>::new(pairs)).map_err(|e| ApiError::bad(e.0))
}

/// A query that does not fit its struct; the message is what the client reads.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct QueryError(String);

impl de::Error for QueryError {
    fn custom<M: std::fmt::Display>(msg: M) -> Self {
        QueryError(msg.to_string())
    }

    fn unknown_field(field: &str, expected: &'static [&'static str]) -> Self {
        let hint = if expected.is_empty() {
            "this route takes none".to_string()
        } else {
            format!("allowed: {}", expected.join(", "))
        };
        QueryError(format!("unknown query parameter `{field}` ({hint})"))
    }

    fn duplicate_field(field: &'static str) -> Self {
        QueryError(format!("query parameter `{field}` is given more than once"))
    }

    fn missing_field(field: &'static str) -> Self {
        QueryError(format!("query parameter `{field}` is required"))
    }
}

/// One parameter's value, with its name for the messages.
struct Value<'de> {
    name: Cow<'de, str>,
    raw: Cow<'de, str>,
}

impl Value<'_> {
    /// The value, unless it is blank.
    fn text(&self) -> Result<&str, QueryError> {
        if self.raw.trim().is_empty() {
            return Err(QueryError(format!("query parameter `{}` is empty", self.name)));
        }
        Ok(&self.raw)
    }
}

impl<'de> de::IntoDeserializer<'de, QueryError> for Value<'de> {
    type Deserializer = Self;

    fn into_deserializer(self) -> Self {
        self
    }
}

/// Integer fields parse the text themselves, so the message can name the parameter.
macro_rules! whole_numbers {
    ($($method:ident $visit:ident $t:ty;)*) => {$(
        fn $method<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, QueryError> {
            let s = self.text()?;
            let v: $t = s.trim().parse().map_err(|_| {
                QueryError(format!("`{}` must be a whole number, got `{s}`", self.name))
            })?;
            visitor.$visit(v)
        }
    )*};
}

impl<'de> de::Deserializer<'de> for Value<'de> {
    type Error = QueryError;

    /// Everything but integers is read as the (non-blank) text.
    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, QueryError> {
        self.text()?;
        match self.raw {
            Cow::Borrowed(s) => visitor.visit_borrowed_str(s),
            Cow::Owned(s) => visitor.visit_string(s),
        }
    }

    /// A parameter that is present is `Some`; an absent one never reaches here.
    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, QueryError> {
        visitor.visit_some(self)
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, QueryError> {
        visitor.visit_newtype_struct(self)
    }

    whole_numbers! {
        deserialize_u8 visit_u8 u8;
        deserialize_u16 visit_u16 u16;
        deserialize_u32 visit_u32 u32;
        deserialize_u64 visit_u64 u64;
        deserialize_i8 visit_i8 i8;
        deserialize_i16 visit_i16 i16;
        deserialize_i32 visit_i32 i32;
        deserialize_i64 visit_i64 i64;
    }

    serde::forward_to_deserialize_any! {
        bool f32 f64 i128 u128 char str string bytes byte_buf unit unit_struct seq tuple
        tuple_struct map struct enum identifier ignored_any
    }
}

/// A whole number in a path segment (a prototype index, a job id) in `min..=max`.
pub fn parse_int(s: &str, name: &str, min: u64, max: u64) -> Result<u64, ApiError> {
    let v: u64 =
        s.trim().parse().map_err(|_| ApiError::bad(format!("`{name}` must be a whole number, got `{s}`")))?;
    check_range(v, name, min, max)
}

/// `v` if it is in `min..=max`.
pub fn check_range(v: u64, name: &str, min: u64, max: u64) -> Result<u64, ApiError> {
    if v < min || v > max {
        return Err(ApiError::bad(format!("`{name}` must be between {min} and {max}, got {v}")));
    }
    Ok(v)
}

/// `state=v1,v2,…`: finite f32s, at most [`MAX_STATE_VALUES`] of them.
pub struct StateParam(pub Vec<f32>);

impl<'de> serde::Deserialize<'de> for StateParam {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Numbers;
        impl Visitor<'_> for Numbers {
            type Value = StateParam;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("comma-separated numbers")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<StateParam, E> {
                parse_state(s).map(StateParam).map_err(E::custom)
            }
        }
        d.deserialize_str(Numbers)
    }
}

/// `v1,v2,...` → finite f32s.
pub fn parse_state(s: &str) -> Result<Vec<f32>, ApiError> {
    let mut out = Vec::new();
    for (i, part) in s.split(',').enumerate() {
        if i >= MAX_STATE_VALUES {
            return Err(ApiError::bad(format!("state has more than {MAX_STATE_VALUES} values")));
        }
        let part = part.trim();
        let v: f32 =
            part.parse().map_err(|_| ApiError::bad(format!("state value {i} (`{part}`) is not a number")))?;
        if !v.is_finite() {
            return Err(ApiError::bad(format!("state value {i} (`{part}`) is not a finite number")));
        }
        out.push(v);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    struct Q {
        name: String,
        n: Option<u64>,
    }

    fn err<T: DeserializeOwned>(q: &str) -> String {
        match from_query::<T>(Some(q)) {
            Ok(_) => panic!("`{q}` was accepted"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn values_decode_and_absent_options_are_none() {
        let q: Q = from_query(Some("name=a%2Cb+c&n=%207")).unwrap();
        assert_eq!((q.name.as_str(), q.n), ("a,b c", Some(7)));
        let q: Q = from_query(Some("name=x")).unwrap();
        assert_eq!(q.n, None);
        assert!(from_query::<NoParams>(None).is_ok());
    }

    #[test]
    fn each_wrong_query_names_its_parameter() {
        assert_eq!(err::<Q>("name=a&x=1"), "unknown query parameter `x` (allowed: name, n)");
        assert_eq!(err::<NoParams>("x=1"), "unknown query parameter `x` (this route takes none)");
        assert_eq!(err::<Q>("name=a&name=b"), "query parameter `name` is given more than once");
        assert_eq!(err::<Q>("n=1"), "query parameter `name` is required");
        assert_eq!(err::<Q>("name=%20"), "query parameter `name` is empty");
        assert_eq!(err::<Q>("name=a&n="), "query parameter `n` is empty");
        assert_eq!(err::<Q>("name=a&n=1.5"), "`n` must be a whole number, got `1.5`");
        assert_eq!(err::<Q>("name=a&n=-1"), "`n` must be a whole number, got `-1`");
    }
}
