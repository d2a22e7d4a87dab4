//! The one progress-bar style of the command-line tools: a message, a bar, the count and the
//! elapsed time with an estimate of what is left.

use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar over `len` items of `unit` (for example "scans", "steps"; empty for none),
/// showing `message` before the bar.
pub fn bar(len: u64, message: impl Into<String>, unit: &str) -> ProgressBar {
    let unit = if unit.is_empty() { String::new() } else { format!(" {unit}") };
    let template = format!("{{msg}} {{bar:40}} {{pos}}/{{len}}{unit} [{{elapsed_precise}} < {{eta_precise}}]");
    let style = ProgressStyle::with_template(&template).expect("the template is fixed but for the unit");
    let bar = ProgressBar::new(len).with_style(style);
    bar.set_message(message.into());
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bar carries the message and length it was made with (a unit with braces would
    /// make the template invalid; the units used are plain words).
    #[test]
    fn bar_has_its_length_and_message() {
        let b = bar(7, "encoding", "scans");
        assert_eq!(b.length(), Some(7));
        assert_eq!(b.message(), "encoding");
    }
}
