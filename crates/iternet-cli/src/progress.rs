//! Progress bars for long loops (hidden when stderr is not a terminal or under `--quiet`).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `len` items with a message, elapsed time and ETA.
pub fn bar(len: u64, message: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:30}] {pos}/{len} {prefix} {elapsed_precise} ETA {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    pb.set_message(message.to_string());
    pb
}
