//! CI's burn-wgpu tests, run beside the other steps. On Mesa's software Vulkan driver they compile shaders on one
//! core (on a fresh machine about 20 s each; 4 and 3 minutes while burn-wgpu had kernel fusion and autotune, which
//! CI's build no longer has), while `cargo test` runs its test binaries one at a time. So
//! `cargo xtask ci` builds every test once, starts the wgpu test binaries one after the other on a thread of their
//! own, runs the rest of the suite, ci-regress and the Python package meanwhile, and waits for them at the end. A
//! step that fails kills the one still running (`Drop`), so no test outlives the task.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

/// One test executable that cargo built: its package's directory (cargo runs a test there and exports it as
/// `CARGO_MANIFEST_DIR`, which the tests read to find the repository) and the binary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct TestBinary {
    pub package_dir: PathBuf,
    pub exe: PathBuf,
}

/// The test names a libtest binary lists (`BIN --list --format terse`: one `NAME: test` line each; benches left
/// out). The workspace run skips exactly these names (`--exact --skip`): a substring `--skip wgpu` also skipped,
/// silently, any other test whose name held `wgpu`.
pub(crate) fn listed_tests(listing: &str) -> Vec<String> {
    listing.lines().filter_map(|l| l.strip_suffix(": test")).map(str::to_owned).collect()
}

/// The executables of the test targets named `target` among cargo's `--message-format=json` messages (one JSON
/// object a line; other lines are ignored).
pub(crate) fn test_binaries(messages: &str, target: &str) -> Result<Vec<TestBinary>> {
    let mut found = Vec::new();
    for line in messages.lines().filter(|l| l.starts_with('{')) {
        let v: serde_json::Value =
            serde_json::from_str(line).with_context(|| format!("cargo printed a message that is not JSON: {line}"))?;
        if v["reason"] != "compiler-artifact" || v["target"]["name"] != target {
            continue;
        }
        if !v["target"]["kind"].as_array().is_some_and(|k| k.iter().any(|k| k == "test")) {
            continue;
        }
        let (Some(exe), Some(manifest)) = (v["executable"].as_str(), v["manifest_path"].as_str()) else {
            bail!("cargo's artifact message for test target `{target}` has no executable or manifest path: {line}");
        };
        let package_dir = Path::new(manifest).parent().context("a manifest path without a parent")?.to_path_buf();
        found.push(TestBinary { package_dir, exe: PathBuf::from(exe) });
    }
    Ok(found)
}

/// How one background command ended.
#[derive(Debug)]
pub(crate) struct Outcome {
    pub label: String,
    /// Its stdout and stderr, interleaved as written.
    pub log: PathBuf,
    pub status: std::io::Result<ExitStatus>,
    pub wall: Duration,
}

/// Commands run one after the other on a thread, each with its output in a log file.
#[derive(Debug)]
pub(crate) struct Background {
    cancel: Arc<AtomicBool>,
    thread: Option<JoinHandle<Vec<Outcome>>>,
}

impl Background {
    /// Starts `jobs` (label, command, log file), in order, at once.
    pub(crate) fn start(jobs: Vec<(String, Command, PathBuf)>) -> Self {
        let cancel = Arc::new(AtomicBool::new(false));
        let c = Arc::clone(&cancel);
        let thread = std::thread::spawn(move || {
            let mut done = Vec::new();
            for (label, mut cmd, log) in jobs {
                if c.load(Ordering::SeqCst) {
                    break;
                }
                let start = Instant::now();
                let status = spawn_logged(&mut cmd, &log).and_then(|child| wait_or_kill(child, &c));
                done.push(Outcome { label, log, status, wall: start.elapsed() });
            }
            done
        });
        Self { cancel, thread: Some(thread) }
    }

    /// Waits for every command and returns how each ended.
    pub(crate) fn finish(mut self) -> Result<Vec<Outcome>> {
        let thread = self.thread.take().context("the background commands were already collected")?;
        thread.join().map_err(|_| anyhow::anyhow!("the thread that ran the background commands panicked"))
    }
}

impl Drop for Background {
    /// Kills the command still running (a step before the end failed) and stops the rest.
    fn drop(&mut self) {
        if let Some(thread) = self.thread.take() {
            self.cancel.store(true, Ordering::SeqCst);
            let _ = thread.join();
        }
    }
}

fn spawn_logged(cmd: &mut Command, log: &Path) -> std::io::Result<Child> {
    if let Some(dir) = log.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let out = File::create(log)?;
    let err = out.try_clone()?;
    cmd.stdin(Stdio::null()).stdout(out).stderr(err).spawn()
}

/// Polls the child until it exits, or kills it once `cancel` is set.
fn wait_or_kill(mut child: Child, cancel: &AtomicBool) -> std::io::Result<ExitStatus> {
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(status);
        }
        if cancel.load(Ordering::SeqCst) {
            child.kill()?;
            return child.wait();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    fn sh(script: &str) -> Command {
        let mut c = Command::new("sh");
        c.args(["-c", script]);
        c
    }

    #[test]
    fn finds_the_named_test_targets_executables_in_cargos_messages() {
        let messages = r#"{"reason":"compiler-artifact","manifest_path":"/r/crates/a/Cargo.toml","target":{"name":"backend_wgpu","kind":["test"]},"executable":"/t/debug/deps/backend_wgpu-1"}
{"reason":"compiler-artifact","manifest_path":"/r/crates/a/Cargo.toml","target":{"name":"a","kind":["lib"]},"executable":null}
{"reason":"compiler-artifact","manifest_path":"/r/crates/b/Cargo.toml","target":{"name":"backend_wgpu","kind":["bin"]},"executable":"/t/debug/backend_wgpu"}
{"reason":"compiler-artifact","manifest_path":"/r/crates/c/Cargo.toml","target":{"name":"backend_wgpu","kind":["test"]},"executable":"/t/debug/deps/backend_wgpu-2"}
{"reason":"build-finished","success":true}"#;
        let found = test_binaries(messages, "backend_wgpu").unwrap();
        assert_eq!(
            found,
            vec![
                TestBinary { package_dir: "/r/crates/a".into(), exe: "/t/debug/deps/backend_wgpu-1".into() },
                TestBinary { package_dir: "/r/crates/c".into(), exe: "/t/debug/deps/backend_wgpu-2".into() },
            ]
        );
        let broken =
            r#"{"reason":"compiler-artifact","target":{"name":"backend_wgpu","kind":["test"]},"executable":null}"#;
        assert!(test_binaries(broken, "backend_wgpu").unwrap_err().to_string().contains("no executable"));
    }

    #[test]
    fn lists_the_test_names_of_a_terse_listing() {
        let listing = "one_field_step_on_wgpu_equals_flex: test\nmodule::slow_case: test\nbig: bench\n\n";
        assert_eq!(listed_tests(listing), ["one_field_step_on_wgpu_equals_flex", "module::slow_case"]);
        assert!(listed_tests("").is_empty());
    }

    #[test]
    fn runs_each_command_in_turn_with_its_log_and_status() {
        let dir = std::env::temp_dir().join(format!("xtask-background-{}", std::process::id()));
        let jobs = vec![
            ("ok".to_string(), sh("echo out; echo err >&2"), dir.join("ok.log")),
            ("fails".to_string(), sh("echo broken; exit 3"), dir.join("fails.log")),
        ];
        let done = Background::start(jobs).finish().unwrap();
        assert_eq!(done.iter().map(|o| o.label.as_str()).collect::<Vec<_>>(), ["ok", "fails"]);
        assert!(done[0].status.as_ref().unwrap().success());
        assert_eq!(done[1].status.as_ref().unwrap().code(), Some(3));
        assert_eq!(std::fs::read_to_string(&done[0].log).unwrap(), "out\nerr\n");
        assert_eq!(std::fs::read_to_string(&done[1].log).unwrap(), "broken\n");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn dropping_kills_the_running_command_and_skips_the_rest() {
        let dir = std::env::temp_dir().join(format!("xtask-background-drop-{}", std::process::id()));
        let marker = dir.join("second-ran");
        let jobs = vec![
            ("slow".to_string(), sh("sleep 30"), dir.join("slow.log")),
            ("second".to_string(), sh(&format!("touch {}", marker.display())), dir.join("second.log")),
        ];
        let bg = Background::start(jobs);
        std::thread::sleep(Duration::from_millis(300));
        let start = Instant::now();
        drop(bg);
        assert!(start.elapsed() < Duration::from_secs(5), "drop waited {:?} for `sleep 30`", start.elapsed());
        assert!(!marker.exists(), "the command after the killed one ran");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
