//! Progress of a long stage: an indicatif bar with the total and ETA on a terminal; when
//! standard error is not a terminal (a log, CI), one line every 10 s with the same figures.
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;

/// A bar for `total` items of `what` (e.g. "poses") in the stage `stage`.
pub fn bar(total: u64, stage: &str, what: &str) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(Some(total), ProgressDrawTarget::hidden());
    if std::io::stderr().is_terminal() {
        pb.set_draw_target(ProgressDrawTarget::stderr());
        pb.set_style(
            ProgressStyle::with_template(&format!(
                "      {stage}: {{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {what}, ETA {{eta}}"
            ))
            .expect("valid template")
            .progress_chars("=> "),
        );
    } else {
        // Logged: a line every 10 s (indicatif draws a hidden bar nowhere; we print ourselves).
        let stage = stage.to_string();
        let what = what.to_string();
        let weak = pb.downgrade();
        std::thread::spawn(move || loop {
            std::thread::sleep(std::time::Duration::from_secs(10));
            let Some(pb) = weak.upgrade() else { return };
            if pb.is_finished() {
                return;
            }
            let (pos, len) = (pb.position(), pb.length().unwrap_or(0));
            let eta =
                if pos > 0 { format!(", ETA {} s", pb.eta().as_secs()) } else { String::new() };
            eprintln!("      {stage}: {pos}/{len} {what}, {} s{eta}", pb.elapsed().as_secs());
        });
    }
    pb
}
