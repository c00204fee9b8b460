//! Command-line values of the controller's own types.

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use controller::config::ControllerKind;

/// Parses a controller name, listing every controller with its description in `--help`.
pub fn controller_kind() -> impl TypedValueParser<Value = ControllerKind> {
    PossibleValuesParser::new(
        ControllerKind::ALL.map(|k| PossibleValue::new(k.name()).help(k.description())),
    )
    .try_map(|name| name.parse::<ControllerKind>())
}
