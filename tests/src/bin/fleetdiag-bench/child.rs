//! The receiver child: this binary re-executed as `sink` or `service`,
//! driven over its stdin and stdout.

use super::*;

pub(super) struct ChildProc {
    pub(super) child: Child,
    stdin: ChildStdin,
    stdout: std::io::BufReader<ChildStdout>,
}

impl ChildProc {
    pub(super) fn spawn(args: &[&str]) -> ChildProc {
        Self::spawn_env(args, &[])
    }

    pub(super) fn spawn_env(args: &[&str], env: &[(&str, String)]) -> ChildProc {
        let mut child = Command::new(std::env::current_exe().expect("exe"))
            .args(args)
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn child");
        let stdin = child.stdin.take().expect("stdin");
        let mut stdout = std::io::BufReader::new(child.stdout.take().expect("stdout"));
        let mut line = String::new();
        stdout.read_line(&mut line).expect("ready line");
        assert_eq!(line.trim(), "ready", "child said {line:?}");
        ChildProc {
            child,
            stdin,
            stdout,
        }
    }

    pub(super) fn ask(&mut self, what: &str) -> String {
        writeln!(self.stdin, "{what}").expect("ask");
        self.stdin.flush().expect("flush");
        let mut line = String::new();
        self.stdout.read_line(&mut line).expect("answer");
        line.trim().to_string()
    }

    pub(super) fn finish(mut self) {
        drop(self.stdin);
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline {
            if self.child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
    }
}
