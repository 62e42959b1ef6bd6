//! What the three binaries share about talking to a terminal: output that survives a closed
//! pipe, usage errors on one line, and the flag that SIGINT and SIGTERM raise.

use std::sync::atomic::{AtomicBool, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);

/// Makes SIGINT and SIGTERM raise the process' stop flag ([`stop_requested`]) instead of
/// killing it, so that it can leave its run cleanly (its shared memory removed). Idempotent;
/// false if another handler was installed first (the process then keeps that one).
pub fn stop_on_signals() -> bool {
    static INSTALLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *INSTALLED.get_or_init(|| ctrlc::set_handler(|| STOP.store(true, Ordering::Relaxed)).is_ok())
}

/// Whether SIGINT or SIGTERM arrived (see [`stop_on_signals`]).
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// The stop flag itself, for code that takes an `&AtomicBool`.
pub fn stop_flag() -> &'static AtomicBool {
    &STOP
}

/// Whether `endpoint` is `tcp/HOST:PORT` (the one form the gateways take); the error names
/// `flag`.
pub fn check_tcp_endpoint(flag: &str, endpoint: &str) -> Result<(), String> {
    let ok = endpoint
        .strip_prefix("tcp/")
        .and_then(|rest| rest.rsplit_once(':'))
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if ok {
        Ok(())
    } else {
        Err(format!(
            "{flag} `{endpoint}`: expected tcp/HOST:PORT, e.g. tcp/0.0.0.0:7447"
        ))
    }
}

/// `println!` that ignores a closed stdout: a pipe whose reader went away (`| head -1`) must
/// not kill a process mid-run with a panic.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// `eprintln!` that ignores a closed stderr, for the same reason as [`say!`].
#[macro_export]
macro_rules! tell {
    ($($arg:tt)*) => {{
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

/// A command-line parser's rendered error (clap's: an `error:` line, sometimes followed by
/// the missing arguments, a usage line and a hint) as one line that keeps what was wrong:
/// the usage and hint lines go, the rest is joined.
pub fn one_line_error(rendered: &str) -> String {
    let parts: Vec<&str> = rendered
        .lines()
        .map(str::trim)
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .filter(|l| !l.is_empty())
        .collect();
    if parts.is_empty() {
        return "error: bad arguments".to_string();
    }
    parts.join(" ")
}

/// A binary's arguments parsed, or how it exits without running: 0 after `--help` or
/// `--version` (printed), 2 after a usage error (said on one line, naming the flag at fault).
pub fn parse_args<C: clap::Parser>() -> Result<C, std::process::ExitCode> {
    match C::try_parse() {
        Ok(cli) => Ok(cli),
        Err(e) if !e.use_stderr() => {
            let _ = e.print();
            Err(std::process::ExitCode::SUCCESS)
        }
        Err(e) => {
            crate::tell!("{}", one_line_error(&e.render().to_string()));
            Err(std::process::ExitCode::from(2))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_argument_error_keeps_the_arguments_on_one_line() {
        let clap = "error: the following required arguments were not provided:\n  --env <ID>\n  \
                    --episodes <EPISODES>\n\nUsage: actor rollout --env <ID> --episodes <EPISODES>\n\n\
                    For more information, try '--help'.\n";
        assert_eq!(
            one_line_error(clap),
            "error: the following required arguments were not provided: --env <ID> --episodes <EPISODES>"
        );
        let tip = "error: unexpected argument '--foo' found\n\n  tip: to pass '--foo' as a value, use '-- --foo'\n\nUsage: learner [OPTIONS]\n";
        assert_eq!(
            one_line_error(tip),
            "error: unexpected argument '--foo' found tip: to pass '--foo' as a value, use '-- --foo'"
        );
        assert_eq!(one_line_error(""), "error: bad arguments");
    }
}
