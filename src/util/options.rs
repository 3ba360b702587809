//! The error every options struct's `check()` returns when one of its values is out
//! of range (as COLMAP's `Options::Check`): which option, its value, what it must be.

/// An option value out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid option {name}: {value} (must be {expected})")]
pub struct InvalidOption {
    pub name: &'static str,
    pub value: String,
    pub expected: &'static str,
}

/// `Err(InvalidOption)` unless `ok`.
pub fn require(
    ok: bool,
    name: &'static str,
    value: impl ToString,
    expected: &'static str,
) -> Result<(), InvalidOption> {
    if ok {
        Ok(())
    } else {
        Err(InvalidOption {
            name,
            value: value.to_string(),
            expected,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::require;

    #[test]
    fn names_the_option_its_value_and_its_range() {
        assert!(require(true, "x", 1, "positive").is_ok());
        let err = require(false, "max_error_px", -1.5, "positive").unwrap_err();
        assert_eq!(err.name, "max_error_px");
        assert_eq!(
            err.to_string(),
            "invalid option max_error_px: -1.5 (must be positive)"
        );
    }
}
