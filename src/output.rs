//! What every command prints for people: the global `--quiet` flag, the progress of long work
//! and lengths in millimetres.
//!
//! Progress follows one rule for every command and every stage of `helperbones run`:
//! - standard error is a terminal: an indicatif bar (total and ETA) or, where the total is not
//!   known in advance, a spinner, cleared when the work ends;
//! - standard error is not a terminal (a log, CI, a pipe): no bars and no periodic lines; only
//!   the plain lines the commands print at the start and end of each stage (with its totals);
//! - `--quiet`: nothing on standard error but warnings and the error line.
//!
//! Lengths are stored in metres (every JSON file) and printed in millimetres with their unit,
//! with the percentage of the mesh height (its Y extent) where that helps compare meshes.
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};

static QUIET: AtomicBool = AtomicBool::new(false);

/// Sets the process-wide `--quiet` (the binary does it once, from its global flag).
pub fn set_quiet(quiet: bool) {
    QUIET.store(quiet, Ordering::Relaxed);
}

/// True under `--quiet`: no progress bars and no progress lines.
pub fn quiet() -> bool {
    QUIET.load(Ordering::Relaxed)
}

/// True when progress bars are drawn: standard error is a terminal and not `--quiet`.
pub fn interactive() -> bool {
    !quiet() && std::io::stderr().is_terminal()
}

/// Prints a progress line on standard error unless `--quiet` (warnings and errors do not go
/// through here: they always print).
pub fn note(line: impl AsRef<str>) {
    if !quiet() {
        eprintln!("{}", line.as_ref());
    }
}

/// A bar for `total` items of `what` (e.g. "poses") of the work `label`: elapsed time, the bar,
/// `pos/total what`, the ETA and the bar's message. Hidden unless [`interactive`].
pub fn bar(total: u64, label: &str, what: &str) -> ProgressBar {
    if !interactive() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{label:>12}: {{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what}, ETA {{eta}} {{msg}}"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb
}

/// A spinner for work of unknown length (`label`: the work, `msg`: what it is doing), ticking
/// every 200 ms with the elapsed time. Hidden unless [`interactive`].
pub fn spinner(label: &str, msg: &str) -> ProgressBar {
    if !interactive() {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
    pb.set_style(
        ProgressStyle::with_template(&format!(
            "{label:>12}: {{elapsed_precise}} {{spinner}} {{msg}}"
        ))
        .expect("valid template"),
    );
    pb.set_message(msg.to_string());
    pb.enable_steady_tick(std::time::Duration::from_millis(200));
    pb
}

/// A length given in metres, printed in millimetres with the unit: `0.0034734` -> `3.47 mm`.
/// Two decimals from 1 mm up, three significant digits below (`0.0123 mm`), `0 mm` for zero.
pub fn mm(metres: f64) -> String {
    let x = metres * 1e3;
    if !x.is_finite() {
        return format!("{x} mm");
    }
    let a = x.abs();
    if a == 0.0 {
        "0 mm".into()
    } else if a >= 1.0 {
        format!("{x:.2} mm")
    } else if a >= 1e-3 {
        // Three significant digits (the nudge keeps 0.1 from reading as 0.0999...).
        let decimals = (2.0 - (a * (1.0 + 1e-9)).log10().floor()) as usize;
        format!("{x:.decimals$} mm")
    } else {
        format!("{x:.2e} mm")
    }
}

/// A length in metres as [`mm`] and as a percentage of `height` (metres; the mesh's Y extent):
/// `3.47 mm (0.163 % of the height)`; just the millimetres when `height` is not positive.
pub fn mm_of_height(metres: f64, height: f64) -> String {
    if height > 0.0 && height.is_finite() {
        format!("{} ({:.3} % of the height)", mm(metres), 100.0 * metres / height)
    } else {
        mm(metres)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn millimetres_with_units() {
        assert_eq!(mm(3.4734e-3), "3.47 mm");
        assert_eq!(mm(0.0), "0 mm");
        assert_eq!(mm(0.1e-3), "0.100 mm");
        assert_eq!(mm(1.234e-5), "0.0123 mm");
        assert_eq!(mm(0.25), "250.00 mm");
        assert_eq!(mm(-2e-3), "-2.00 mm");
        assert_eq!(mm_of_height(4.29e-3, 2.129), "4.29 mm (0.202 % of the height)");
        assert_eq!(mm_of_height(4.29e-3, 0.0), "4.29 mm");
    }
}
