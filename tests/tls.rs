//! TLS end to end: the `particled` daemon listening on `tls/127.0.0.1:PORT`, commanded by the
//! `particled` CLI, with a CA and certificates made here at test time.
//!
//! - Server-authenticated TLS: a client that trusts the CA commands the daemon; one that does
//!   not trust it (no CA, or another CA) gets no session (the CLI's exit status 1) and
//!   changes nothing.
//! - Mutual TLS with the shipped config/zenoh/tls.json5 and tls-client.json5: the client whose
//!   certificate's CN is in the policy's `operators` subject (`cert_common_names`) commands;
//!   a client with another CN reads (info, state) but its commands reach nothing; a client
//!   with no certificate, or one another CA signed, or that does not trust the CA, gets no
//!   session.
//!
//! The shipped files take their certificates from `config/zenoh/certs/` under the working
//! directory, so the daemon and the clients run in a temporary directory holding the
//! certificates there; variants of the shipped files are the shipped text with a line or a
//! path replaced, so the examples cannot drift from what is tested.
#![cfg(unix)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use particled::daemon::bus::free_loopback_port;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use tempfile::TempDir;

/// How long the daemon may take to answer its first `info`.
const START_DEADLINE: Duration = Duration::from_secs(15);
/// How long one CLI run may take before the test kills it and fails.
const CLI_DEADLINE: Duration = Duration::from_secs(20);
/// The CLI's `--timeout`: how long it waits for each reply. Short, because the denied
/// commands below wait for all of it.
const REPLY_TIMEOUT: &str = "1";

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn shipped(name: &str) -> PathBuf {
    root().join("config/zenoh").join(name)
}

// --- certificates -------------------------------------------------------------------------

/// A certificate authority: its certificate (PEM) and what signs with its key.
struct Ca {
    pem: String,
    issuer: Issuer<'static, KeyPair>,
}

impl Ca {
    fn new(name: &str) -> Ca {
        let mut params = CertificateParams::new(Vec::<String>::new()).expect("no names");
        params.distinguished_name.push(DnType::CommonName, name);
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let key = KeyPair::generate().expect("a CA key");
        let cert = params.self_signed(&key).expect("the CA signs itself");
        Ca {
            pem: cert.pem(),
            issuer: Issuer::new(params, key),
        }
    }

    /// A certificate with common name `cn` for `names` (subject alternative names; IP
    /// addresses are written as such), for a server or a client: (certificate, key) in PEM.
    fn sign(&self, cn: &str, names: &[&str], usage: ExtendedKeyUsagePurpose) -> (String, String) {
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let mut params = CertificateParams::new(names).expect("valid names");
        params.distinguished_name.push(DnType::CommonName, cn);
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![usage];
        params.use_authority_key_identifier_extension = true;
        let key = KeyPair::generate().expect("a key");
        let cert = params.signed_by(&key, &self.issuer).expect("the CA signs");
        (cert.pem(), key.serialize_pem())
    }
}

/// A temporary working directory with `config/zenoh/certs/` holding:
/// - `ca.pem`, the CA; `daemon.pem` and `daemon-key.pem`, the daemon's, for 127.0.0.1 and
///   localhost; `operator.pem`/`operator-key.pem` and `viewer.pem`/`viewer-key.pem`, clients
///   with those CNs;
/// - `other-ca.pem`, another CA, and `stranger.pem`/`stranger-key.pem`, a client it signed
///   whose CN is `operator`.
fn workdir() -> TempDir {
    let dir = tempfile::Builder::new()
        .prefix("particled-tls-")
        .tempdir()
        .expect("a temporary directory");
    let certs = dir.path().join("config/zenoh/certs");
    std::fs::create_dir_all(&certs).expect("create the certificate directory");
    let write = |name: &str, text: &str| {
        std::fs::write(certs.join(name), text).unwrap_or_else(|e| panic!("write {name}: {e}"))
    };
    let ca = Ca::new("particled test CA");
    write("ca.pem", &ca.pem);
    let (cert, key) = ca.sign(
        "particled daemon",
        &["127.0.0.1", "localhost"],
        ExtendedKeyUsagePurpose::ServerAuth,
    );
    write("daemon.pem", &cert);
    write("daemon-key.pem", &key);
    for cn in ["operator", "viewer"] {
        let (cert, key) = ca.sign(cn, &[], ExtendedKeyUsagePurpose::ClientAuth);
        write(&format!("{cn}.pem"), &cert);
        write(&format!("{cn}-key.pem"), &key);
    }
    let other = Ca::new("another CA");
    write("other-ca.pem", &other.pem);
    let (cert, key) = other.sign("operator", &[], ExtendedKeyUsagePurpose::ClientAuth);
    write("stranger.pem", &cert);
    write("stranger-key.pem", &key);
    dir
}

/// The shipped config `name` with each `(from, to)` replaced (every `from` must be in it),
/// written to `dir/file`.
fn variant(dir: &Path, name: &str, file: &str, replace: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(shipped(name)).expect("read the shipped config");
    for (from, to) in replace {
        assert!(text.contains(from), "{name} no longer contains {from:?}");
        text = text.replace(from, to);
    }
    let path = dir.join(file);
    std::fs::write(&path, text).expect("write the config variant");
    path
}

// --- processes ----------------------------------------------------------------------------

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// `particled run` on `tls/127.0.0.1:<port>`; killed when dropped.
struct Daemon {
    child: Child,
    log: PathBuf,
    port: u16,
}

impl Daemon {
    /// Starts the daemon in `dir` with Zenoh configuration `zenoh` on a free port (another
    /// one if something takes the port first), and waits until `client` gets its `info`.
    fn start(dir: &Path, zenoh: &Path, client: &Path) -> Daemon {
        for attempt in 0.. {
            let port = free_loopback_port().expect("a free loopback port");
            let log = dir.join(format!("daemon-{port}.log"));
            let out = std::fs::File::create(&log).expect("create the daemon log");
            let err = out.try_clone().expect("share the log");
            let scene = root().join("config/scenes/particle_on_line.toml");
            let child = Command::new(env!("CARGO_BIN_EXE_particled"))
                .current_dir(dir)
                .arg("run")
                .arg("--scene")
                .arg(&scene)
                .arg("--zenoh")
                .arg(zenoh)
                .args(["--listen", &endpoint(port)])
                .stdin(Stdio::null())
                .stdout(out)
                .stderr(err)
                .spawn()
                .expect("start particled run");
            let mut daemon = Daemon { child, log, port };
            match daemon.wait_until_ready(dir, client) {
                Ok(()) => return daemon,
                Err(log) if attempt < 4 && log.contains("in use") => continue,
                Err(log) => panic!("the TLS daemon did not start:\n{log}"),
            }
        }
        unreachable!("the loop returns or panics")
    }

    /// Polls `info` until it succeeds; the daemon's log if the daemon exits first.
    fn wait_until_ready(&mut self, dir: &Path, client: &Path) -> Result<(), String> {
        let start = Instant::now();
        loop {
            if let Some(status) = self.child.try_wait().expect("poll the daemon") {
                return Err(format!("exited with {status}:\n{}", self.log()));
            }
            let out = cli(dir, client, self.port, &["info"]);
            if out.status.success() {
                return Ok(());
            }
            assert!(
                start.elapsed() < START_DEADLINE,
                "the daemon did not answer info within {START_DEADLINE:?}: {}\n--- daemon log\n{}",
                text(&out.stderr),
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn endpoint(port: u16) -> String {
    format!("tls/127.0.0.1:{port}")
}

/// Runs `particled <args> --zenoh <zenoh> --connect tls/127.0.0.1:<port>` in `dir`.
fn cli(dir: &Path, zenoh: &Path, port: u16, args: &[&str]) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_particled"))
        .current_dir(dir)
        .args(args)
        .arg("--zenoh")
        .arg(zenoh)
        .args(["--connect", &endpoint(port), "--timeout", REPLY_TIMEOUT])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run particled");
    let start = Instant::now();
    while child.try_wait().expect("poll particled").is_none() {
        if start.elapsed() > CLI_DEADLINE {
            let _ = child.kill();
            panic!("particled {args:?} did not finish within {CLI_DEADLINE:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().expect("particled's output")
}

/// A client's view of the daemon: its configuration file, run in the working directory.
struct Client<'a> {
    dir: &'a Path,
    zenoh: PathBuf,
    port: u16,
}

impl Client<'_> {
    fn run(&self, args: &[&str]) -> Output {
        cli(self.dir, &self.zenoh, self.port, args)
    }

    /// Runs the verb and requires it to succeed; its standard output.
    fn ok(&self, args: &[&str]) -> String {
        let out = self.run(args);
        assert!(
            out.status.success(),
            "particled {args:?} with {} failed with {:?}: {}",
            self.zenoh.display(),
            out.status.code(),
            text(&out.stderr)
        );
        text(&out.stdout)
    }

    /// Runs the verb and requires exit status 1 (the CLI's status for no session, no daemon
    /// and no reply); its standard error.
    fn fails(&self, args: &[&str]) -> String {
        let out = self.run(args);
        assert_eq!(
            out.status.code(),
            Some(1),
            "particled {args:?} with {}: stdout {:?}, stderr {:?}",
            self.zenoh.display(),
            text(&out.stdout),
            text(&out.stderr)
        );
        text(&out.stderr)
    }

    /// Requires the verb to get no session: the daemon is unreachable for this client.
    fn unreachable(&self, args: &[&str]) {
        let err = self.fails(args);
        let expected = format!("error: no daemon found at {}", endpoint(self.port));
        assert!(err.contains(&expected), "{expected:?} not in {err:?}");
    }

    /// Requires the command to reach no one: discovery works, and the daemon's policy drops
    /// the query on the cmd key, so it ends with no reply at all.
    fn unanswered(&self, args: &[&str]) {
        let err = self.fails(args);
        assert!(
            err.contains("error: nothing answered particled/particle_on_line/cmd/"),
            "{args:?}: {err:?}"
        );
    }

    fn penalty_k(&self) -> String {
        self.ok(&["param", "get", "penalty.k"]).trim().to_string()
    }
}

/// The tick of `<kind> at tick <N> (t = <t> s)`.
fn tick(out: &str, kind: &str) -> u64 {
    let line = out.trim();
    line.strip_prefix(kind)
        .and_then(|r| r.strip_prefix(" at tick "))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("expected `{kind} at tick N (t = ...)`, got {line:?}"))
}

// --- the tests ----------------------------------------------------------------------------

#[test]
fn over_tls_only_clients_that_trust_the_ca_reach_the_daemon() {
    let dir = workdir();
    let dir = dir.path();
    // The shipped daemon file without mutual TLS and without the policy (which names
    // certificates' CNs, so it needs mutual TLS): server-authenticated TLS only.
    let daemon_file = variant(
        dir,
        "tls.json5",
        "daemon-tls.json5",
        &[
            ("enable_mtls: true", "enable_mtls: false"),
            (
                "access_control: {\n    enabled: true,",
                "access_control: {\n    enabled: false,",
            ),
        ],
    );
    // Clients without a certificate of their own.
    let trusting = variant(
        dir,
        "tls-client.json5",
        "trusting.json5",
        &[("enable_mtls: true", "enable_mtls: false")],
    );
    let daemon = Daemon::start(dir, &daemon_file, &trusting);
    let port = daemon.port;
    let client = |zenoh: PathBuf| Client { dir, zenoh, port };

    let trusting = client(trusting);
    tick(&trusting.ok(&["param", "set", "penalty.k=2000"]), "applied");
    assert_eq!(trusting.penalty_k(), "penalty.k = 2000");
    let paused = tick(&trusting.ok(&["ctl", "pause"]), "paused");
    let stepped = tick(&trusting.ok(&["ctl", "step", "3"]), "applied");
    assert_eq!(stepped, paused + 3);

    // Without the CA the daemon's certificate is not trusted (the system's roots did not
    // sign it); nor when another CA is the root.
    let no_ca = client(variant(
        dir,
        "tls-client.json5",
        "no-ca.json5",
        &[
            ("enable_mtls: true", "enable_mtls: false"),
            ("root_ca_certificate: \"config/zenoh/certs/ca.pem\",", ""),
        ],
    ));
    no_ca.unreachable(&["param", "set", "penalty.k=3000"]);
    let other_ca = client(variant(
        dir,
        "tls-client.json5",
        "other-ca.json5",
        &[
            ("enable_mtls: true", "enable_mtls: false"),
            ("certs/ca.pem", "certs/other-ca.pem"),
        ],
    ));
    other_ca.unreachable(&["param", "set", "penalty.k=3000"]);
    other_ca.unreachable(&["info"]);
    assert_eq!(trusting.penalty_k(), "penalty.k = 2000", "nothing changed");

    // The shipped client file presents a certificate the daemon does not ask for: it
    // connects all the same.
    let shipped_client = client(shipped("tls-client.json5"));
    assert_eq!(shipped_client.penalty_k(), "penalty.k = 2000");
    drop(daemon);
}

#[test]
fn with_mutual_tls_the_operators_cn_commands_and_other_cns_only_read() {
    let dir = workdir();
    let dir = dir.path();
    let operator_file = shipped("tls-client.json5");
    let daemon = Daemon::start(dir, &shipped("tls.json5"), &operator_file);
    let port = daemon.port;
    let client = |zenoh: PathBuf| Client { dir, zenoh, port };
    let client_variant = |file: &str, replace: &[(&str, &str)]| {
        client(variant(dir, "tls-client.json5", file, replace))
    };

    // The operator (CN `operator`, in the `operators` subject) commands.
    let operator = client(operator_file);
    let info = operator.ok(&["info"]);
    assert!(info.contains("name        particle_on_line"), "{info}");
    tick(&operator.ok(&["param", "set", "penalty.k=2000"]), "applied");
    assert_eq!(operator.penalty_k(), "penalty.k = 2000");

    // The viewer (CN `viewer`) reads: info is answered, states arrive.
    let viewer = client_variant("viewer.json5", &[("certs/operator", "certs/viewer")]);
    let info = viewer.ok(&["info"]);
    assert!(info.contains("name        particle_on_line"), "{info}");
    let states = viewer.ok(&["watch", "state", "--count", "2"]);
    assert_eq!(states.lines().count(), 2, "{states}");
    assert!(states.lines().all(|l| l.starts_with("tick ")), "{states}");
    // But its commands (queries on cmd keys) reach nothing.
    viewer.unanswered(&["param", "set", "penalty.k=5000"]);
    viewer.unanswered(&["param", "get", "penalty.k"]);
    viewer.unanswered(&["ctl", "pause"]);
    assert_eq!(operator.penalty_k(), "penalty.k = 2000", "the viewer's set");
    let paused = tick(&operator.ok(&["ctl", "pause"]), "paused");
    viewer.unanswered(&["ctl", "step", "5"]);
    let stepped = tick(&operator.ok(&["ctl", "step", "3"]), "applied");
    assert_eq!(stepped, paused + 3, "the viewer's step did not run");

    // No session for a client that presents no certificate, ...
    let no_cert = client_variant(
        "no-cert.json5",
        &[("enable_mtls: true", "enable_mtls: false")],
    );
    no_cert.unreachable(&["param", "set", "penalty.k=3000"]);
    // ... nor one whose certificate (CN `operator`) another CA signed, ...
    let stranger = client_variant("stranger.json5", &[("certs/operator", "certs/stranger")]);
    stranger.unreachable(&["param", "set", "penalty.k=3000"]);
    // ... nor one that does not trust the daemon's CA.
    let other_ca = client_variant(
        "other-ca.json5",
        &[
            ("certs/ca.pem", "certs/other-ca.pem"),
            ("certs/operator", "certs/stranger"),
        ],
    );
    other_ca.unreachable(&["param", "set", "penalty.k=3000"]);
    let no_ca = client_variant(
        "no-ca.json5",
        &[("root_ca_certificate: \"config/zenoh/certs/ca.pem\",", "")],
    );
    no_ca.unreachable(&["param", "set", "penalty.k=3000"]);
    assert_eq!(operator.penalty_k(), "penalty.k = 2000", "nothing changed");
    drop(daemon);
}
