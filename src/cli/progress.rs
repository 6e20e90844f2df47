//! Progress bars and spinners of the commands (`indicatif`, drawn on stderr): hidden when
//! stdout is not a terminal (output piped or redirected, a service) and with `--json`, so
//! that machine-read output and logs hold no redraws.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::time::Duration;

/// A progress bar or spinner, or nothing when hidden (see the module doc).
pub struct Progress {
    bar: ProgressBar,
}

/// Whether progress is drawn for a command run with or without `--json`.
pub fn visible(json: bool) -> bool {
    !json && std::io::stdout().is_terminal()
}

impl Progress {
    /// A bar of `len` steps named by `what` (e.g. "frames").
    pub fn bar(len: u64, what: &str, json: bool) -> Progress {
        let bar = ProgressBar::with_draw_target(Some(len), target(json));
        let style = ProgressStyle::with_template(&format!(
            "[{{bar:30}}] {{pos}}/{{len}} {what} ({{elapsed}}, {{eta}} left)"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("#>-");
        bar.set_style(style);
        Progress { bar }
    }

    /// A spinner saying `message` until finished.
    pub fn spinner(message: &str, json: bool) -> Progress {
        let bar = ProgressBar::with_draw_target(None, target(json));
        let style = ProgressStyle::with_template("{spinner} {msg} ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_spinner());
        bar.set_style(style);
        bar.set_message(message.to_string());
        bar.enable_steady_tick(Duration::from_millis(120));
        Progress { bar }
    }

    /// Sets the number of steps done.
    pub fn set(&self, done: u64) {
        self.bar.set_position(done);
    }

    /// Prints a line of the command's output on stdout without tearing the bar.
    pub fn println(&self, line: &str) -> std::io::Result<()> {
        self.bar
            .suspend(|| crate::cli::write_line(format_args!("{line}")))
    }

    /// Removes the bar or spinner.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

fn target(json: bool) -> ProgressDrawTarget {
    if visible(json) {
        ProgressDrawTarget::stderr()
    } else {
        ProgressDrawTarget::hidden()
    }
}
