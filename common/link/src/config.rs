//! Configuration files of the services: a TOML file read into a settings struct (every
//! field optional in the file, missing ones keep their defaults), and the settings in
//! force written back as TOML (`--print-config`).

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Why a configuration file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read the configuration file {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid TOML, or holds a key or a value these settings do not have.
    #[error("configuration file {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's account (line, column, key).
        message: String,
    },
}

/// Read the settings in the TOML file `path`.
pub fn read_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
    parse_toml(&text).map_err(|message| ConfigError::Parse { path: path.display().to_string(), message })
}

/// Parse settings from TOML text (the error names the line and the key).
pub fn parse_toml<T: DeserializeOwned>(text: &str) -> Result<T, String> {
    toml::from_str(text).map_err(|e| e.to_string().trim_end().to_owned())
}

/// The settings as a TOML document.
pub fn to_toml<T: Serialize>(settings: &T) -> String {
    toml::to_string_pretty(settings).expect("settings structs serialise to TOML")
}

/// The settings in force as a TOML document for `--print-config`: a first comment line names
/// `program` and the optional settings that are not set (TOML has no "none", so they are
/// absent from the document; each may be given in the file or as a flag).
pub fn printed<T: Serialize>(program: &str, settings: &T, unset: &[&str]) -> String {
    let mut head = format!("# {program} settings in force");
    if !unset.is_empty() {
        head += &format!("; not set (none by default): {}", unset.join(", "));
    }
    format!("{head}\n{}", to_toml(settings))
}

/// Put a flag's value over a setting when the flag was given.
pub fn over<T: Clone>(setting: &mut T, flag: &Option<T>) {
    if let Some(v) = flag {
        setting.clone_from(v);
    }
}

/// Put a flag's value over an optional setting when the flag was given.
pub fn over_opt<T: Clone>(setting: &mut Option<T>, flag: &Option<T>) {
    if flag.is_some() {
        setting.clone_from(flag);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Settings {
        rate: f64,
        name: String,
        inner: Inner,
    }

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Inner {
        steps: usize,
    }

    impl Default for Settings {
        fn default() -> Self {
            Self { rate: 2.0, name: "a".into(), inner: Inner::default() }
        }
    }

    impl Default for Inner {
        fn default() -> Self {
            Self { steps: 3 }
        }
    }

    /// A file names only what it changes; the rest keeps its default, and the written
    /// settings read back the same.
    #[test]
    fn missing_keys_keep_defaults_and_output_round_trips() {
        let s: Settings = parse_toml("rate = 5.0\n[inner]\n").unwrap();
        assert_eq!(s, Settings { rate: 5.0, ..Settings::default() });
        assert_eq!(parse_toml::<Settings>(&to_toml(&s)).unwrap(), s);
    }

    /// A misspelt key is refused by name, and a file that cannot be read names its path.
    #[test]
    fn unknown_keys_and_missing_files_are_named() {
        let e = parse_toml::<Settings>("[inner]\nstep = 4\n").unwrap_err();
        assert!(e.contains("step") && e.contains("line 2"), "{e}");
        let e = read_toml::<Settings>(Path::new("/nonexistent/broker.toml")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/broker.toml"), "{e}");
    }
}
