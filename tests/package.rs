//! What a new user installs and runs (issue 13 items 3 and 4): the shipped configurations find the
//! shipped models from a checkout, whatever the working directory; and the Debian package
//! (`scripts/package`) holds what it should, and its `mqnavd` passes `--check-config` on its own
//! configurations inside a tree the package is extracted into.
//!
//! The package test needs `dpkg-deb` and cargo-deb; where one is missing it says so and passes,
//! unless MQNAV_REQUIRE_PACKAGE=1 (scripts/test sets it after installing cargo-deb), where a
//! missing cargo-deb fails.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const DAEMON: &str = env!("CARGO_BIN_EXE_mqnavd");

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// `mqnavd --config CONFIG --check-config`, run in `cwd`.
fn check_config(daemon: &Path, config: &Path, cwd: &Path) -> Output {
    Command::new(daemon)
        .arg("--config")
        .arg(config)
        .arg("--check-config")
        .current_dir(cwd)
        .env("NO_COLOR", "1")
        .output()
        .unwrap_or_else(|e| panic!("running {}: {e}", daemon.display()))
}

/// The network line of `--check-config`'s summary: the model path as the daemon resolved it.
fn network_line(stdout: &str) -> &str {
    stdout
        .lines()
        .find(|l| l.trim_start().starts_with("network"))
        .unwrap_or_else(|| panic!("no network line in:\n{stdout}"))
}

#[test]
fn shipped_configs_find_the_shipped_model_from_any_directory() {
    let elsewhere = tempfile::tempdir().unwrap();
    let model = repo()
        .join("models/quadrotor-compact.onnx")
        .canonicalize()
        .unwrap();
    for name in ["ardupilot.yaml", "px4.yaml"] {
        // An absolute --config from an unrelated directory, and a bare one from its own folder.
        for (config, cwd) in [
            (
                repo().join("config").join(name),
                elsewhere.path().to_path_buf(),
            ),
            (PathBuf::from(name), repo().join("config")),
        ] {
            let out = check_config(Path::new(DAEMON), &config, &cwd);
            let (stdout, stderr) = (text(&out.stdout), text(&out.stderr));
            assert!(
                out.status.success(),
                "{name} from {}: {:?}\n{stderr}",
                cwd.display(),
                out.status
            );
            let line = network_line(&stdout);
            assert!(
                line.contains(&model.display().to_string()),
                "{name}: not the checkout's model: {line}"
            );
            // Shipped on (issue 11 item 6), and the summary says so.
            assert!(
                line.contains("used in GNSS outages"),
                "{name}: the network is not on in outages: {line}"
            );
        }
    }
}

#[test]
fn a_missing_model_or_key_is_a_setup_error_naming_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let etc = dir.path().join("etc");
    std::fs::create_dir(&etc).unwrap();
    let cwd = tempfile::tempdir().unwrap();
    for (yaml, key, missing) in [
        (
            "model: {path: ../models/nope.onnx}\n",
            "model.path",
            "../models/nope.onnx",
        ),
        (
            "link: {signing_key_file: signing.key}\n",
            "link.signing_key_file",
            "signing.key",
        ),
    ] {
        let config = etc.join("mqnavd.yaml");
        std::fs::write(&config, yaml).unwrap();
        let out = check_config(Path::new(DAEMON), &config, cwd.path());
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(78), "{yaml}: {stderr}");
        // Looked for beside the config, not in the working directory.
        let looked = etc.join(missing);
        for part in [
            config.display().to_string(),
            key.into(),
            looked.display().to_string(),
        ] {
            assert!(
                stderr.contains(&part),
                "{yaml}: {part:?} missing from {stderr}"
            );
        }
    }
}

/// A tool the package test needs, or why it is skipped (None).
fn tool(args: &[&str], required: bool) -> Option<()> {
    let ok = Command::new(args[0])
        .args(&args[1..])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        let msg = format!("`{}` is not available", args.join(" "));
        assert!(!required, "{msg} and MQNAV_REQUIRE_PACKAGE=1");
        eprintln!("SKIPPED: the Debian package test: {msg}");
        return None;
    }
    Some(())
}

/// Run `cmd`, which must succeed; its stdout.
fn run_ok(cmd: &mut Command) -> String {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("running {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?}: {:?}\n{}\n{}",
        out.status,
        text(&out.stdout),
        text(&out.stderr)
    );
    text(&out.stdout)
}

/// `dpkg-deb ARGS… DEB [DIR]`: its stdout.
fn dpkg_deb(args: &[&str], deb: &Path, dir: Option<&Path>) -> String {
    run_ok(Command::new("dpkg-deb").args(args).arg(deb).args(dir))
}

/// The value of `key` in a unit's `[Service]` section (last assignment wins, as in systemd).
fn unit_value<'a>(unit: &'a str, key: &str) -> Option<&'a str> {
    unit.lines()
        .map(str::trim)
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| l.split_once('='))
        .filter(|(k, _)| k.trim() == key)
        .map(|(_, v)| v.trim())
        .next_back()
}

#[test]
fn the_debian_package_installs_a_daemon_that_finds_its_models() {
    let required = std::env::var_os("MQNAV_REQUIRE_PACKAGE").is_some_and(|v| v == "1");
    if tool(&["dpkg-deb", "--version"], false).is_none()
        || tool(&["cargo", "deb", "--version"], required).is_none()
    {
        return;
    }
    let out_dir = tempfile::tempdir().unwrap();
    // The dev-profile binaries this test run was built with, packed without a build.
    run_ok(
        Command::new(repo().join("scripts/package"))
            .args(["--dev", "-o"])
            .arg(out_dir.path()),
    );
    let debs: Vec<PathBuf> = std::fs::read_dir(out_dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "deb"))
        .collect();
    assert_eq!(debs.len(), 1, "{debs:?}");
    let deb = &debs[0];

    // Files: exactly these places, every model with its metadata, and no data set.
    let listing = dpkg_deb(&["-c"], deb, None);
    let files: BTreeSet<String> = listing
        .lines()
        .filter(|l| !l.starts_with('d'))
        .filter_map(|l| l.split_whitespace().last())
        .map(|p| p.trim_start_matches('.').to_string())
        .collect();
    for want in [
        "/usr/bin/mqnavd",
        "/usr/bin/mqnav",
        "/usr/share/mqnav/models/quadrotor-compact.onnx",
        "/usr/share/mqnav/models/quadrotor-compact.json",
        "/usr/share/mqnav/models/rccar-compact.onnx",
        "/usr/share/mqnav/models/rccar-compact.json",
        "/etc/mqnav/ardupilot.yaml",
        "/etc/mqnav/px4.yaml",
        "/usr/lib/systemd/system/mqnavd.service",
    ] {
        assert!(files.contains(want), "{want} not packaged:\n{listing}");
    }
    for f in &files {
        let placed = [
            "/usr/bin/",
            "/usr/share/mqnav/models/",
            "/usr/share/doc/mqnav/",
        ]
        .iter()
        .any(|p| f.starts_with(p))
            || f.starts_with("/etc/mqnav/") && f.ends_with(".yaml")
            || f == "/usr/lib/systemd/system/mqnavd.service";
        assert!(placed, "unexpected file in the package: {f}");
        assert!(
            ![".npy", ".csv", ".npz"].iter().any(|x| f.ends_with(x)),
            "data in the package: {f}"
        );
    }
    let root = tempfile::tempdir().unwrap();
    let root = root.path();
    dpkg_deb(&["-x"], deb, Some(root));
    for f in files
        .iter()
        .filter(|f| f.starts_with("/usr/share/mqnav/models/"))
    {
        let Some(stem) = f.strip_suffix(".onnx") else {
            continue;
        };
        // The metadata beside it, naming the network's checksum and the data it was trained on
        // (weights trained on a data set that may not be redistributed cite it; the data stays out).
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(root.join(format!(".{stem}.json"))).unwrap(),
        )
        .unwrap();
        let onnx = std::fs::read(root.join(format!(".{f}"))).unwrap();
        let sha: String = {
            use sha2::Digest;
            sha2::Sha256::digest(&onnx)
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect()
        };
        assert_eq!(meta["sha256"].as_str(), Some(sha.as_str()), "{f}");
        let cites = meta["training"]["data"].as_array().map_or(0, |d| d.len());
        assert!(cites > 0, "{f}: its metadata cites no training data");
        let shipped = std::fs::read(
            repo()
                .join("models")
                .join(Path::new(f).file_name().unwrap()),
        );
        assert_eq!(
            shipped.ok().as_deref(),
            Some(&onnx[..]),
            "{f} is not models/'s"
        );
    }

    // Control: conffiles, the user, maintainer scripts that enable and start nothing.
    let info = dpkg_deb(&["-I"], deb, None);
    assert!(info.contains("Package: mqnav"), "{info}");
    let depends = info
        .lines()
        .find(|l| l.trim_start().starts_with("Depends:"));
    assert!(depends.is_some_and(|d| d.contains("adduser")), "{info}");
    let control = tempfile::tempdir().unwrap();
    dpkg_deb(&["-e"], deb, Some(control.path()));
    let read = |name: &str| std::fs::read_to_string(control.path().join(name)).unwrap_or_default();
    let conffiles = read("conffiles");
    let conffiles: BTreeSet<&str> = conffiles.lines().collect();
    assert_eq!(
        conffiles,
        BTreeSet::from(["/etc/mqnav/ardupilot.yaml", "/etc/mqnav/px4.yaml"])
    );
    let postinst = read("postinst");
    assert!(
        postinst.contains("adduser --system") && postinst.contains(" mqnav\n"),
        "postinst makes no system user mqnav:\n{postinst}"
    );
    for script in ["preinst", "postinst", "prerm", "postrm"] {
        let s = read(script);
        for line in s.lines().map(str::trim).filter(|l| !l.starts_with('#')) {
            // deb-systemd-helper enable only after `was-enabled`: an upgrade keeps the admin's
            // choice; nothing is enabled or started that was not.
            let starts = ["systemctl start", "systemctl enable", "systemctl restart"]
                .iter()
                .chain(&["deb-systemd-invoke start", "deb-systemd-invoke restart"])
                .any(|c| line.contains(c));
            assert!(!starts, "{script} starts or enables the service: {line}");
        }
        if s.contains("deb-systemd-helper enable") {
            assert!(
                s.contains("was-enabled"),
                "{script} enables unconditionally:\n{s}"
            );
        }
    }

    // The scripts run as dpkg runs them, with the tools they call stubbed (logging their
    // arguments; the service was not enabled before): a fresh install makes the user, reloads
    // the units and enables or starts nothing; removal and purge go through.
    let stubs = tempfile::tempdir().unwrap();
    let log = stubs.path().join("calls.log");
    for tool in [
        "adduser",
        "systemctl",
        "deb-systemd-helper",
        "deb-systemd-invoke",
    ] {
        let stub = stubs.path().join(tool);
        std::fs::write(
            &stub,
            "#!/bin/sh\necho \"$(basename \"$0\") $*\" >>\"$STUB_LOG\"\n\
             case \"$*\" in *was-enabled*) exit 1 ;; esac\n",
        )
        .unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&stub, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    for (script, arg) in [
        ("postinst", "configure"),
        ("prerm", "remove"),
        ("postrm", "remove"),
        ("postrm", "purge"),
    ] {
        let path = control.path().join(script);
        run_ok(
            Command::new("sh")
                .arg(&path)
                .arg(arg)
                .env("PATH", format!("{}:/usr/bin:/bin", stubs.path().display()))
                .env("STUB_LOG", &log),
        );
        let calls = std::fs::read_to_string(&log).unwrap_or_default();
        if script == "postinst" {
            assert!(
                calls.contains("adduser --system") && calls.contains(" mqnav\n"),
                "postinst configure made no system user mqnav: {calls}"
            );
        }
        for line in calls.lines() {
            let w: Vec<&str> = line.split_whitespace().collect();
            let verb = w.iter().find(|a| !a.starts_with('-') && **a != w[0]);
            let acts = matches!(
                verb,
                Some(&"enable" | &"start" | &"restart" | &"reload-or-restart")
            );
            assert!(
                !acts,
                "{script} {arg} enables or starts the service: {line}"
            );
        }
        std::fs::remove_file(&log).ok();
    }

    // The unit: the repository's, its paths present in the tree, its user the one postinst makes.
    let unit_file = root.join("usr/lib/systemd/system/mqnavd.service");
    let unit = std::fs::read_to_string(&unit_file).unwrap();
    assert_eq!(
        unit,
        std::fs::read_to_string(repo().join("systemd/mqnavd.service")).unwrap()
    );
    let exec = unit_value(&unit, "ExecStart").expect("ExecStart=");
    let bin = exec.split_whitespace().next().unwrap();
    assert!(
        root.join(&bin[1..]).is_file(),
        "ExecStart's {bin} is not packaged"
    );
    let config_arg = exec
        .split_whitespace()
        .skip_while(|a| *a != "--config")
        .nth(1);
    assert_eq!(
        config_arg.map(|c| c.starts_with("/etc/mqnav/")),
        Some(true),
        "{exec}"
    );
    let models = unit_value(&unit, "ReadOnlyPaths").expect("ReadOnlyPaths=");
    let models = models.trim_start_matches('-');
    assert!(
        root.join(&models[1..]).is_dir(),
        "ReadOnlyPaths={models} is not packaged"
    );
    assert_eq!(unit_value(&unit, "User"), Some("mqnav"));

    // The installed configs are the checkout's, but for the model path, and the installed
    // daemon finds the installed model from them (rooted in the extracted tree by the rule that
    // relative paths are read from the config's folder).
    let daemon = root.join("usr/bin/mqnavd");
    let cwd = tempfile::tempdir().unwrap();
    for name in ["ardupilot.yaml", "px4.yaml"] {
        let installed = std::fs::read_to_string(root.join("etc/mqnav").join(name)).unwrap();
        let checkout = std::fs::read_to_string(repo().join("config").join(name)).unwrap();
        let differ: Vec<(&str, &str)> = installed
            .lines()
            .zip(checkout.lines())
            .filter(|(a, b)| a != b)
            .collect();
        assert_eq!(
            installed.lines().count(),
            checkout.lines().count(),
            "{name}"
        );
        assert_eq!(differ.len(), 1, "{name}: {differ:?}");
        assert!(
            differ[0]
                .0
                .trim_start()
                .starts_with("path: ../../usr/share/mqnav/models/"),
            "{name}: {differ:?}"
        );
        let out = check_config(&daemon, &root.join("etc/mqnav").join(name), cwd.path());
        assert!(
            out.status.success(),
            "installed {name}: {:?}\n{}",
            out.status,
            text(&out.stderr)
        );
        let model = root
            .join("usr/share/mqnav/models/quadrotor-compact.onnx")
            .canonicalize()
            .unwrap();
        let stdout = text(&out.stdout);
        let line = network_line(&stdout);
        assert!(
            line.contains(&model.display().to_string()),
            "{name}: {line}"
        );
    }
}
