//! The deployment files parse and say what matters: image, ports, probes, GPU request,
//! session affinity, the tokens secret, hardening; and the Dockerfile builds the way the
//! README says.

use std::fs;

use mmvi_tests::repo_root;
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
    let tokens_vol = spec["volumes"].as_vec().unwrap().iter().find(|v| !v["secret"].is_badvalue()).expect("a secret volume");
    assert_eq!(tokens_vol["secret"]["secretName"].as_str(), Some("mmvi-tokens"));
    let mount = c["volumeMounts"]
        .as_vec()
        .unwrap()
        .iter()
        .find(|m| m["name"].as_str() == tokens_vol["name"].as_str())
        .expect("tokens volume mounted");
    assert!(tokens_path.starts_with(mount["mountPath"].as_str().unwrap()), "{tokens_path} under the secret mount");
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
    let read_timeout: u64 = ann["nginx.ingress.kubernetes.io/proxy-read-timeout"].as_str().unwrap().parse().unwrap();
    assert!(read_timeout >= 600, "WebSocket sessions need a long read timeout");
    let backend = &i["spec"]["rules"][0]["http"]["paths"][0]["backend"]["service"];
    assert_eq!(backend["name"].as_str(), Some("mmvi"));
}

#[test]
fn pvc_is_shared_and_hpa_scales_on_sessions() {
    let p = one_doc("deploy/k8s/pvc.yaml", "PersistentVolumeClaim");
    assert_eq!(str_list(&p["spec"]["accessModes"]), vec!["ReadWriteMany"]);
    let h = one_doc("deploy/k8s/hpa.yaml", "HorizontalPodAutoscaler");
    assert_eq!(h["spec"]["scaleTargetRef"]["name"].as_str(), Some("mmvi"));
    let m = &h["spec"]["metrics"][0];
    assert_eq!(m["type"].as_str(), Some("Pods"));
    assert_eq!(m["pods"]["metric"]["name"].as_str(), Some("mmvi_sessions"));
    // The metric exists in the service's Prometheus output.
    let metrics_src = fs::read_to_string(repo_root().join("server/src/service/metrics.rs")).unwrap_or_default();
    assert!(metrics_src.contains("mmvi_sessions"), "server/src/service/metrics.rs exports mmvi_sessions");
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
