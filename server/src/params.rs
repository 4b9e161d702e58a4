//! Strict parsing of query strings and values: unknown, empty or repeated parameters, values
//! that are not numbers or not finite, and values beyond the documented limits are rejected
//! with a message that says which parameter and why.

use crate::error::ApiError;
use std::borrow::Cow;

/// The most numbers one `state` may hold.
pub const MAX_STATE_VALUES: usize = 4096;

/// The parameters of one query string, each given at most once. Values borrow from the query
/// unless they needed percent-decoding (this is on `/explain`'s hot path; routes take ≤ 3).
pub struct Params<'q>(Vec<(Cow<'q, str>, Cow<'q, str>)>);

impl<'q> Params<'q> {
    /// Parses `query`, allowing only the names in `allowed`.
    pub fn parse(query: Option<&'q str>, allowed: &[&str]) -> Result<Self, ApiError> {
        let mut map: Vec<(Cow<'q, str>, Cow<'q, str>)> = Vec::new();
        for (k, v) in form_urlencoded::parse(query.unwrap_or("").as_bytes()) {
            if !allowed.contains(&k.as_ref()) {
                let hint = if allowed.is_empty() {
                    "this route takes none".to_string()
                } else {
                    format!("allowed: {}", allowed.join(", "))
                };
                return Err(ApiError::bad(format!("unknown query parameter `{k}` ({hint})")));
            }
            if map.iter().any(|(seen, _)| *seen == k) {
                return Err(ApiError::bad(format!("query parameter `{k}` is given more than once")));
            }
            map.push((k, v));
        }
        for (k, v) in &map {
            if v.trim().is_empty() {
                return Err(ApiError::bad(format!("query parameter `{k}` is empty")));
            }
        }
        Ok(Self(map))
    }

    pub fn str(&self, name: &str) -> Option<&str> {
        self.0.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_ref())
    }

    pub fn required(&self, name: &str) -> Result<&str, ApiError> {
        self.str(name).ok_or_else(|| ApiError::bad(format!("query parameter `{name}` is required")))
    }

    /// An integer in `min..=max`, or `default` when absent.
    pub fn int(&self, name: &str, default: u64, min: u64, max: u64) -> Result<u64, ApiError> {
        match self.str(name) {
            None => Ok(default),
            Some(s) => parse_int(s, name, min, max),
        }
    }
}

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
