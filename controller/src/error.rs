//! Why a configuration was refused: callers act on the variant and the field, the message is
//! for the user.

use std::path::PathBuf;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Not TOML, an unknown field, a wrong type (toml's message names the key and the line).
    #[error("{0}")]
    Syntax(String),
    /// A field of the old flat format (version 1), with where it lives now.
    #[error(
        "`{old}` is a format_version 1 key: since format_version 2 it is `{new}` (README, *Configuration*)"
    )]
    MovedKey { old: String, new: String },
    #[error("config format_version {found} is not supported (this build reads format_version {supported})")]
    Version { found: i64, supported: i64 },
    /// A value out of its range; `field` is its TOML path (e.g. `shaper.linear_vel_max_m_s`).
    #[error("{message}")]
    Refused { field: String, message: String },
    #[error("config {path}: {source}")]
    InFile {
        path: PathBuf,
        #[source]
        source: Box<ConfigError>,
    },
}

impl ConfigError {
    pub fn refused(field: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigError::Refused {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The same refusal for a field one table down (`table.field`, message prefixed).
    pub fn within(self, table: &str) -> Self {
        match self {
            ConfigError::Refused { field, message } => ConfigError::Refused {
                field: format!("{table}.{field}"),
                message: format!("{table}: {message}"),
            },
            other => other,
        }
    }

    /// The TOML path of the refused field, if a value was refused.
    pub fn field(&self) -> Option<&str> {
        match self {
            ConfigError::Refused { field, .. } => Some(field),
            ConfigError::InFile { source, .. } => source.field(),
            _ => None,
        }
    }
}
