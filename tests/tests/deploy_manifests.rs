//! The deployment files parse and say what matters: image, ports, probes, GPU request,
//! session affinity, the tokens secret, hardening; the Dockerfile builds the way the
//! README says; and `deploy/container-steps.sh` carries the Dockerfile's steps and runs them
//! here, ending in `mmvi serve` answering `/api/health` (`gpu_`: the server opens the renderer).

use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use mmvi_tests::service::{TestServer, get, test_config};
use mmvi_tests::{mmvi_bin, repo_root};
use yaml_rust2::{Yaml, YamlLoader};

fn load_yaml(rel: &str) -> Vec<Yaml> {
    let path = repo_root().join(rel);
    let text = fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    YamlLoader::load_from_str(&text).unwrap_or_else(|e| panic!("{}: not valid YAML: {e}", path.display()))
}

fn one_doc(rel: &str, kind: &str) -> Yaml {
    let docs = load_yaml(rel);
    assert_eq!(docs.len(), 1, "{rel}: expected one document");
    let doc = docs.into_iter().next().unwrap();
    assert_eq!(doc["kind"].as_str(), Some(kind), "{rel}: kind");
    doc
}

fn str_list(y: &Yaml) -> Vec<String> {
    y.as_vec().map(|v| v.iter().filter_map(|s| s.as_str().map(String::from)).collect()).unwrap_or_default()
}

#[test]
fn deployment_requests_a_gpu_probes_health_and_mounts_the_tokens_secret() {
    let d = one_doc("deploy/k8s/deployment.yaml", "Deployment");
    let spec = &d["spec"]["template"]["spec"];
    let c = &spec["containers"][0];
    let image = c["image"].as_str().expect("image");
    assert!(image.contains("mmvi"), "image {image}");
    assert_eq!(c["ports"][0]["containerPort"].as_i64(), Some(8080));
    for probe in ["readinessProbe", "livenessProbe"] {
        assert_eq!(c[probe]["httpGet"]["path"].as_str(), Some("/api/health"), "{probe}");
        assert_eq!(c[probe]["httpGet"]["port"].as_str(), Some("http"), "{probe}");
    }
    for part in ["requests", "limits"] {
        assert_eq!(c["resources"][part]["nvidia.com/gpu"].as_i64(), Some(1), "GPU {part}");
        assert!(c["resources"][part]["memory"].as_str().is_some(), "memory {part}");
    }
    assert_eq!(spec["nodeSelector"]["nvidia.com/gpu.present"].as_str(), Some("true"));
    assert_eq!(spec["securityContext"]["runAsNonRoot"].as_bool(), Some(true));
    // The tokens secret is mounted where the args point.
    let args = str_list(&c["args"]);
    let tokens_arg = args.iter().position(|a| a == "--tokens").expect("--tokens in args");
    let tokens_path = &args[tokens_arg + 1];
    let tokens_vol = spec["volumes"]
        .as_vec()
        .unwrap()
        .iter()
        .find(|v| !v["secret"].is_badvalue())
        .expect("a secret volume");
    assert_eq!(tokens_vol["secret"]["secretName"].as_str(), Some("mmvi-tokens"));
    let mount = c["volumeMounts"]
        .as_vec()
        .unwrap()
        .iter()
        .find(|m| m["name"].as_str() == tokens_vol["name"].as_str())
        .expect("tokens volume mounted");
    assert!(
        tokens_path.starts_with(mount["mountPath"].as_str().unwrap()),
        "{tokens_path} under the secret mount"
    );
    assert_eq!(mount["readOnly"].as_bool(), Some(true));
    // The data directory is the shared claim.
    let data = spec["volumes"].as_vec().unwrap().iter().find(|v| v["name"].as_str() == Some("data")).unwrap();
    assert_eq!(data["persistentVolumeClaim"]["claimName"].as_str(), Some("mmvi-data"));
    let secret = one_doc("deploy/k8s/secret.yaml", "Secret");
    assert_eq!(secret["metadata"]["name"].as_str(), Some("mmvi-tokens"));
    assert!(secret["stringData"]["tokens.toml"].as_str().is_some());
}

#[test]
fn service_and_ingress_keep_a_session_on_its_replica() {
    let s = one_doc("deploy/k8s/service.yaml", "Service");
    assert_eq!(s["spec"]["sessionAffinity"].as_str(), Some("ClientIP"));
    assert_eq!(s["spec"]["ports"][0]["targetPort"].as_str(), Some("http"));
    let i = one_doc("deploy/k8s/ingress.yaml", "Ingress");
    let ann = &i["metadata"]["annotations"];
    assert_eq!(ann["nginx.ingress.kubernetes.io/affinity"].as_str(), Some("cookie"));
    let read_timeout: u64 =
        ann["nginx.ingress.kubernetes.io/proxy-read-timeout"].as_str().unwrap().parse().unwrap();
    assert!(read_timeout >= 600, "WebSocket sessions need a long read timeout");
    let backend = &i["spec"]["rules"][0]["http"]["paths"][0]["backend"]["service"];
    assert_eq!(backend["name"].as_str(), Some("mmvi"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pvc_is_shared_and_hpa_scales_on_sessions() {
    let p = one_doc("deploy/k8s/pvc.yaml", "PersistentVolumeClaim");
    assert_eq!(str_list(&p["spec"]["accessModes"]), vec!["ReadWriteMany"]);
    let h = one_doc("deploy/k8s/hpa.yaml", "HorizontalPodAutoscaler");
    assert_eq!(h["spec"]["scaleTargetRef"]["name"].as_str(), Some("mmvi"));
    let m = &h["spec"]["metrics"][0];
    assert_eq!(m["type"].as_str(), Some("Pods"));
    assert_eq!(m["pods"]["metric"]["name"].as_str(), Some("mmvi_sessions"));
    // The metric the autoscaler reads is in a started server's Prometheus output.
    let srv = TestServer::start_test_backend(test_config(), Duration::from_millis(1)).await;
    let metrics = get(srv.addr, "/metrics", None).await;
    assert_eq!(metrics.status, 200, "GET /metrics: {}", metrics.text());
    let text = metrics.text();
    assert!(
        text.lines().any(|l| l.starts_with("mmvi_sessions ") || l.starts_with("mmvi_sessions{")),
        "GET /metrics has no mmvi_sessions sample:\n{text}"
    );
    srv.shutdown().await;
    let k = load_yaml("deploy/k8s/kustomization.yaml").remove(0);
    for r in str_list(&k["resources"]) {
        assert!(repo_root().join("deploy/k8s").join(&r).exists(), "kustomization lists missing {r}");
    }
}

#[test]
fn compose_runs_the_image_with_a_gpu_health_check_and_data_volume() {
    let c = load_yaml("deploy/compose.yaml").remove(0);
    let s = &c["services"]["mmvi"];
    assert_eq!(s["build"]["dockerfile"].as_str(), Some("deploy/Dockerfile"));
    assert!(str_list(&s["ports"]).contains(&"8080:8080".to_string()));
    assert!(str_list(&s["healthcheck"]["test"]).iter().any(|t| t.contains("/api/health")));
    assert!(str_list(&s["volumes"]).iter().any(|v| v.ends_with(":/var/lib/mmvi/data")));
    let dev = &s["deploy"]["resources"]["reservations"]["devices"][0];
    assert_eq!(dev["driver"].as_str(), Some("nvidia"));
}

#[test]
fn systemd_unit_is_hardened_and_runs_serve() {
    let path = repo_root().join("deploy/systemd/mmvi.service");
    let text = fs::read_to_string(&path).unwrap();
    let mut section = String::new();
    let mut kv = Vec::new();
    for line in text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')) {
        if line.starts_with('[') {
            assert!(line.ends_with(']'), "bad section line {line}");
            section = line.to_string();
            continue;
        }
        let (k, v) = line.split_once('=').unwrap_or_else(|| panic!("not key=value: {line}"));
        kv.push((section.clone(), k.to_string(), v.to_string()));
    }
    let get = |s: &str, k: &str| kv.iter().find(|(ss, kk, _)| ss == s && kk == k).map(|(_, _, v)| v.as_str());
    assert!(get("[Service]", "ExecStart").unwrap().contains("mmvi serve"));
    assert_eq!(get("[Service]", "User"), Some("mmvi"));
    assert_eq!(get("[Service]", "NoNewPrivileges"), Some("yes"));
    assert_eq!(get("[Service]", "ProtectSystem"), Some("strict"));
    assert_eq!(get("[Install]", "WantedBy"), Some("multi-user.target"));
}

#[test]
fn dockerfile_builds_like_the_readme_and_runs_serve_as_non_root() {
    let docker = fs::read_to_string(repo_root().join("deploy/Dockerfile")).unwrap();
    let readme = fs::read_to_string(repo_root().join("README.md")).unwrap();
    let build = docker
        .lines()
        .filter_map(|l| l.trim().strip_prefix("RUN "))
        .find(|l| l.contains("cargo build"))
        .expect("a RUN cargo build step");
    assert!(readme.contains(build.trim()), "README lists the Dockerfile's build step `{build}`");
    assert!(docker.lines().filter(|l| l.starts_with("FROM ")).count() >= 2, "multi-stage");
    assert!(docker.contains("mesa-vulkan-drivers") && docker.contains("libvulkan1"));
    assert!(docker.contains("NVIDIA_DRIVER_CAPABILITIES"));
    assert!(docker.lines().any(|l| l.starts_with("USER ") && !l.contains("root")));
    assert!(docker.contains("HEALTHCHECK") && docker.contains("/api/health"));
    assert!(docker.contains("VOLUME"));
    assert!(docker.contains(r#"ENTRYPOINT ["/usr/local/bin/mmvi", "serve"]"#));
}

/// The Dockerfile's instructions as (keyword, arguments): comments dropped, `\` continuations
/// joined.
fn dockerfile_instructions() -> Vec<(String, String)> {
    let text = fs::read_to_string(repo_root().join("deploy/Dockerfile")).unwrap();
    let mut out = Vec::new();
    let mut current = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.is_empty() || t.starts_with('#') {
            continue;
        }
        match t.strip_suffix('\\') {
            Some(part) => {
                current.push_str(part.trim());
                current.push(' ');
            }
            None => {
                current.push_str(t);
                let (kw, args) = current.split_once(' ').unwrap_or((current.as_str(), ""));
                out.push((kw.to_string(), args.trim().to_string()));
                current.clear();
            }
        }
    }
    out
}

fn instruction<'a>(all: &'a [(String, String)], kw: &str, containing: &str) -> &'a str {
    all.iter()
        .find(|(k, a)| k == kw && a.contains(containing))
        .map(|(_, a)| a.as_str())
        .unwrap_or_else(|| panic!("deploy/Dockerfile has no {kw} instruction with `{containing}`"))
}

/// The words of a bash array assignment `NAME=(a b c)` in the script, one line or several.
fn script_array(script: &str, name: &str) -> Vec<String> {
    let start = script
        .find(&format!("\n{name}=("))
        .unwrap_or_else(|| panic!("deploy/container-steps.sh assigns no array {name}"));
    let body = &script[start + name.len() + 3..];
    let end = body.find(')').unwrap_or_else(|| panic!("{name}=( is not closed"));
    body[..end].split_whitespace().map(String::from).collect()
}

/// The value of a plain assignment `NAME=value` (quotes removed) in the script.
fn script_value(script: &str, name: &str) -> String {
    let prefix = format!("{name}=");
    let line = script
        .lines()
        .find(|l| l.starts_with(&prefix))
        .unwrap_or_else(|| panic!("deploy/container-steps.sh assigns no {name}"));
    line[prefix.len()..].trim_matches('\'').trim_matches('"').to_string()
}

#[test]
fn container_steps_script_carries_the_dockerfiles_commands() {
    let docker = dockerfile_instructions();
    let path = repo_root().join("deploy/container-steps.sh");
    let script = fs::read_to_string(&path).unwrap();
    assert!(script.starts_with("#!/usr/bin/env bash\n"), "a bash script");
    assert!(script.contains("\nset -euo pipefail\n"));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = fs::metadata(&path).unwrap().permissions().mode();
        assert!(mode & 0o111 != 0, "deploy/container-steps.sh is executable (mode {mode:o})");
    }

    // Builder stage: the same build command, and the binary the runtime stage copies.
    let build = instruction(&docker, "RUN", "cargo build");
    assert_eq!(script_array(&script, "BUILD_CMD").join(" "), build, "BUILD_CMD vs the RUN cargo build step");
    let copy = instruction(&docker, "COPY", "--from=builder");
    let from = copy.split_whitespace().nth(1).expect("COPY --from=builder SRC DST");
    let work = instruction(&docker, "WORKDIR", "/");
    let rel = from.strip_prefix(&format!("{work}/")).expect("the binary is copied from WORKDIR");
    assert_eq!(script_value(&script, "BUILD_OUTPUT"), rel);
    // `COPY . .` must not send the host's target/ (gigabytes) or the tokens into the build.
    let ignore =
        fs::read_to_string(repo_root().join(".dockerignore")).expect(".dockerignore beside the context");
    for p in ["target/", "deploy/tokens.toml"] {
        assert!(ignore.lines().any(|l| l.trim() == p), ".dockerignore lists {p}");
    }
    let dst = copy.split_whitespace().nth(2).unwrap();

    // Runtime stage: the same packages, in the same order.
    let apt = instruction(&docker, "RUN", "apt-get install");
    let after = apt.split("--no-install-recommends").nth(1).expect("apt-get install --no-install-recommends");
    let packages: Vec<&str> = after.split("&&").next().unwrap().split_whitespace().collect();
    assert!(packages.contains(&"curl") && packages.contains(&"mesa-vulkan-drivers"), "{packages:?}");
    assert_eq!(script_array(&script, "RUNTIME_PACKAGES"), packages, "RUNTIME_PACKAGES vs apt-get install");

    // ENV: every KEY=VALUE, and nothing else.
    let env: Vec<&str> =
        docker.iter().filter(|(k, _)| k == "ENV").flat_map(|(_, a)| a.split_whitespace()).collect();
    assert!(env.contains(&"MMVI_LISTEN=0.0.0.0:8080"), "{env:?}");
    assert_eq!(script_array(&script, "IMAGE_ENV"), env, "IMAGE_ENV vs the Dockerfile's ENV");

    // USER, ENTRYPOINT (whose program is the copied binary), HEALTHCHECK.
    let user = instruction(&docker, "USER", "");
    assert_eq!(script_value(&script, "IMAGE_USER"), user);
    let entry: Vec<String> =
        serde_json::from_str(instruction(&docker, "ENTRYPOINT", "")).expect("exec-form ENTRYPOINT");
    assert_eq!(entry[0], dst, "the ENTRYPOINT runs the copied binary");
    assert_eq!(script_array(&script, "ENTRYPOINT"), entry, "ENTRYPOINT vs the Dockerfile's");
    let health = instruction(&docker, "HEALTHCHECK", "CMD");
    let cmd = health.split(" CMD ").nth(1).unwrap().trim_end_matches("|| exit 1").trim();
    assert_eq!(script_value(&script, "HEALTHCHECK_CMD"), cmd, "HEALTHCHECK_CMD vs the HEALTHCHECK's CMD");
    let timeout = health
        .split_whitespace()
        .find_map(|w| w.strip_prefix("--timeout="))
        .and_then(|t| t.strip_suffix('s'))
        .expect("HEALTHCHECK --timeout=Ns");
    assert_eq!(script_value(&script, "HEALTHCHECK_TIMEOUT_SECS"), timeout);

    // Compose runs the same health check and adds the tokens secret the script mounts.
    let c = load_yaml("deploy/compose.yaml").remove(0);
    let s = &c["services"]["mmvi"];
    let test = str_list(&s["healthcheck"]["test"]);
    assert_eq!(test[0], "CMD");
    assert_eq!(test[1..].join(" "), cmd, "compose and the Dockerfile run the same health check");
    let tokens = s["environment"]["MMVI_TOKENS"].as_str().expect("compose sets MMVI_TOKENS");
    let secret = str_list(&s["secrets"]);
    assert_eq!(tokens, format!("/run/secrets/{}", secret[0]), "MMVI_TOKENS is the compose secret");
    assert_eq!(script_array(&script, "COMPOSE_ENV"), vec![format!("MMVI_TOKENS={tokens}")]);
}

/// Runs `cmd` with stdout and stderr in files, SIGTERM then SIGKILL after `limit`.
fn run_with_limit(mut cmd: Command, dir: &Path, limit: Duration) -> (std::process::ExitStatus, String) {
    let log = dir.join("output.txt");
    let f = fs::File::create(&log).unwrap();
    let mut child =
        cmd.stdin(Stdio::null()).stdout(f.try_clone().unwrap()).stderr(f).spawn().expect("run the script");
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > limit {
            // SIGTERM first: the script's trap stops the server and removes its folder.
            let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
            std::thread::sleep(Duration::from_secs(10));
            let _ = child.kill();
            let _ = child.wait();
            panic!("the script ran past {limit:?}:\n{}", fs::read_to_string(&log).unwrap_or_default());
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    (status, fs::read_to_string(&log).unwrap())
}

#[test]
fn gpu_container_steps_script_serves_health_with_the_test_binary() {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let tmp = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(repo_root().join("deploy/container-steps.sh"));
    cmd.arg("--bin").arg(mmvi_bin()).args(["--port", &port.to_string(), "--timeout", "90"]);
    // Its staging root goes under our temporary folder, so a leftover would be visible.
    cmd.env("TMPDIR", tmp.path());
    let (status, out) = run_with_limit(cmd, tmp.path(), Duration::from_secs(180));
    assert!(status.success(), "deploy/container-steps.sh failed ({status}):\n{out}");
    // No build and no apt here: the binary is given and the packages are installed.
    assert!(out.contains("skipped: --bin"), "{out}");
    assert!(!out.contains("installing:"), "apt-get ran although the packages are present:\n{out}");
    for p in ["libvulkan1", "mesa-vulkan-drivers", "curl"] {
        assert!(out.contains(&format!("present: {p}")), "{p} checked:\n{out}");
    }
    // The image's environment, on the port asked for.
    assert!(out.contains(&format!("MMVI_LISTEN=0.0.0.0:{port}")), "{out}");
    assert!(out.contains(&format!("mmvi: listening on http://0.0.0.0:{port}")), "{out}");
    // The health answer, as JSON, with the tokens secret in force.
    let health = out
        .lines()
        .find_map(|l| l.strip_prefix("health: "))
        .unwrap_or_else(|| panic!("no health line:\n{out}"));
    let h: serde_json::Value = serde_json::from_str(health).expect("the health answer is JSON");
    assert_eq!(h["status"], "ok");
    assert_eq!(h["auth"], true, "started with the tokens secret");
    assert!(h["version"].as_str().is_some_and(|v| !v.is_empty()));
    // As root the server drops to the image's USER; otherwise it runs as the caller.
    let uid =
        Command::new("id").arg("-u").output().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    let want = match uid.as_deref() {
        Ok("0") => "server process: uid 10001, gid 10001".to_string(),
        Ok(u) => format!("server process: uid {u},"),
        Err(e) => panic!("id -u: {e}"),
    };
    assert!(out.contains(&want), "expected `{want}`:\n{out}");
    assert!(out.contains("without a token: 401"), "{out}");
    assert!(out.contains("with the first token: 200"), "{out}");
    assert!(out.contains("exit status 0") && out.trim_end().ends_with("container-steps: OK"), "{out}");
    // Cleaned up: no staging root left, nothing on the port.
    let left: Vec<_> =
        fs::read_dir(tmp.path()).unwrap().filter_map(Result::ok).map(|e| e.file_name()).collect();
    assert!(left.iter().all(|n| n == "output.txt"), "left behind: {left:?}");
    assert!(std::net::TcpStream::connect(("127.0.0.1", port)).is_err(), "a server still listens on {port}");
}

#[test]
fn container_steps_script_refuses_bad_arguments_clearly() {
    let script = repo_root().join("deploy/container-steps.sh");
    let run = |args: &[&str]| Command::new(&script).args(args).output().expect("run the script");
    let o = run(&["--port", "99999"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--port must be a number in 1..65535"));
    let o = run(&["--bin", "/nonexistent/mmvi", "--port", "1"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/mmvi is not an executable file"));
    let o = run(&["--frobnicate"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown argument `--frobnicate`"));
}

#[test]
fn container_steps_script_reports_a_server_that_does_not_start_and_cleans_up() {
    // `false serve` exits at once with status 1: the script must say so, not wait or hang.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let tmp = tempfile::tempdir().unwrap();
    let mut cmd = Command::new(repo_root().join("deploy/container-steps.sh"));
    cmd.args(["--bin", "/bin/false", "--port", &port.to_string(), "--timeout", "30"]);
    cmd.env("TMPDIR", tmp.path());
    let (status, out) = run_with_limit(cmd, tmp.path(), Duration::from_secs(60));
    assert_eq!(status.code(), Some(1), "{out}");
    assert!(out.contains("mmvi serve exited with status 1 before answering"), "{out}");
    assert!(!out.contains("container-steps: OK"), "{out}");
    let left: Vec<_> =
        fs::read_dir(tmp.path()).unwrap().filter_map(Result::ok).map(|e| e.file_name()).collect();
    assert!(left.iter().all(|n| n == "output.txt"), "the staging root was left behind: {left:?}");
}
