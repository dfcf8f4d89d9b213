//! Progress bars of the long commands: drawn on a terminal, and nothing at all in a log file.

use std::io::IsTerminal;

/// A bar of `len` steps reading `{pos}/{len} WHAT`, hidden when stderr is not a terminal.
pub fn bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let bar = if std::io::stderr().is_terminal() {
        indicatif::ProgressBar::new(len)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!(
            "{{bar:40}} {{pos}}/{{len}} {what} ({{elapsed}}, about {{eta}} left)"
        ))
        .expect("a valid template"),
    );
    bar
}
