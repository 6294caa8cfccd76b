//! The deployment files only use what the binaries have: every command, subcommand, flag
//! and environment variable in `docker-compose.yml`, its env file and the Kubernetes
//! manifests under `deploy/k8s/` is checked against the real binaries' `--help` output, and
//! the ports line up (master listen port = compose port = Service port = workers' URL).
//! Also: the kustomization lists every manifest, and `deploy/Dockerfile` copies every
//! workspace member and ships both binaries as a non-root user.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use poms_tests::{binary, read_env_file, workspace_root};
use serde::Deserialize;
use serde_norway::Value;

/// Environment variables the binaries read outside clap; their help must mention them.
const READ_OUTSIDE_CLAP: &[&str] = &["RUST_LOG"];

/// One process the deployment files start.
#[derive(Debug)]
struct Invocation {
    /// Where it comes from, for messages.
    origin: String,
    argv: Vec<String>,
    /// Environment variables its container sets (the probe commands get none to check).
    env: Vec<String>,
}

/// `--help` of the binaries, cached per (binary, subcommand).
#[derive(Default)]
struct Helps(BTreeMap<(String, Option<String>), String>);

impl Helps {
    fn get(&mut self, binary_name: &str, subcommand: Option<&str>) -> &str {
        self.0
            .entry((binary_name.to_owned(), subcommand.map(str::to_owned)))
            .or_insert_with(|| {
                let mut args: Vec<&str> = subcommand.into_iter().collect();
                args.push("--help");
                let output = std::process::Command::new(binary(binary_name))
                    .args(&args)
                    .output()
                    .expect("binary starts");
                assert!(
                    output.status.success(),
                    "{binary_name} {args:?} failed: {}",
                    String::from_utf8_lossy(&output.stderr)
                );
                String::from_utf8(output.stdout).expect("UTF-8 help")
            })
    }
}

/// The words of a help text, as flags are spelled in it (`-m, --master <MASTER>`).
fn help_words(help: &str) -> BTreeSet<&str> {
    help.split(|c: char| c.is_whitespace() || c == ',' || c == '[' || c == ']')
        .filter(|w| !w.is_empty())
        .collect()
}

/// Subcommand names listed under `Commands:` in a top-level help.
fn subcommands(help: &str) -> BTreeSet<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with(' '))
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

fn check(invocation: &Invocation, helps: &mut Helps) {
    let origin = &invocation.origin;
    let (program, rest) = invocation
        .argv
        .split_first()
        .unwrap_or_else(|| panic!("{origin}: empty command"));
    let program = program.rsplit('/').next().unwrap_or(program);
    let subcommand = match program {
        "poms-master" => {
            let sub = rest
                .first()
                .filter(|s| !s.starts_with('-'))
                .unwrap_or_else(|| panic!("{origin}: poms-master without a subcommand"));
            let known = subcommands(helps.get("poms-master", None));
            assert!(
                known.contains(sub.as_str()),
                "{origin}: poms-master has no subcommand `{sub}` (has {known:?})"
            );
            Some(sub.as_str())
        }
        "poms-worker" => None,
        other => panic!("{origin}: runs `{other}`, which is neither poms-master nor poms-worker"),
    };
    let flags = &rest[usize::from(subcommand.is_some())..];
    let help = helps.get(program, subcommand).to_owned();
    let words = help_words(&help);
    for arg in flags {
        if let Some(flag) = arg.strip_prefix("--") {
            let flag = format!("--{}", flag.split('=').next().unwrap_or(flag));
            assert!(
                words.contains(flag.as_str()),
                "{origin}: `{program} {}` has no flag {flag}:\n{help}",
                subcommand.unwrap_or_default()
            );
        } else if arg.starts_with('-') && arg.len() > 1 {
            panic!("{origin}: short flag {arg}: spell flags out in deployment files");
        }
    }
    for name in &invocation.env {
        let known = help.contains(&format!("[env: {name}]"))
            || help.contains(&format!("[env: {name}="))
            || (READ_OUTSIDE_CLAP.contains(&name.as_str()) && help.contains(name.as_str()));
        assert!(
            known,
            "{origin}: environment variable {name} is not read by `{program} {}`:\n{help}",
            subcommand.unwrap_or_default()
        );
    }
}

fn strings(value: &Value, what: &str) -> Vec<String> {
    match value {
        Value::Null => Vec::new(),
        Value::Sequence(items) => items
            .iter()
            .map(|v| match v {
                Value::String(s) => s.clone(),
                Value::Number(n) => n.to_string(),
                Value::Bool(b) => b.to_string(),
                other => panic!("{what}: not a scalar: {other:?}"),
            })
            .collect(),
        Value::String(s) => s.split_whitespace().map(str::to_owned).collect(),
        other => panic!("{what}: neither a list nor a string: {other:?}"),
    }
}

/// The value of `flag` in `argv` (`--flag VALUE` or `--flag=VALUE`).
fn flag_value<'a>(argv: &'a [String], flag: &str) -> Option<&'a str> {
    let prefix = format!("{flag}=");
    argv.iter().enumerate().find_map(|(i, arg)| {
        if arg == flag {
            argv.get(i + 1).map(String::as_str)
        } else {
            arg.strip_prefix(&prefix)
        }
    })
}

fn port_of(address: &str) -> u16 {
    address
        .rsplit(':')
        .next()
        .and_then(|p| p.trim_end_matches('/').parse().ok())
        .unwrap_or_else(|| panic!("no port in `{address}`"))
}

fn host_of(url: &str) -> &str {
    let rest = url.split("://").nth(1).unwrap_or(url);
    rest.rsplit_once(':').map_or(rest, |(host, _)| host)
}

fn read_yaml_documents(path: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_norway::Deserializer::from_str(&text)
        .map(|doc| Value::deserialize(doc).unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .filter(|v| !v.is_null())
        .collect()
}

// ---------------------------------------------------------------------------------------
// docker-compose.yml

struct Compose {
    invocations: Vec<Invocation>,
    master_listen_port: u16,
    published_target_ports: Vec<u16>,
    worker_master_urls: Vec<String>,
    health_urls: Vec<String>,
    images: BTreeSet<String>,
}

fn compose() -> Compose {
    let root = workspace_root();
    let path = root.join("docker-compose.yml");
    let docs = read_yaml_documents(&path);
    assert_eq!(docs.len(), 1, "docker-compose.yml is one document");
    let services = docs[0]["services"]
        .as_mapping()
        .expect("docker-compose.yml has services");
    let mut compose = Compose {
        invocations: Vec::new(),
        master_listen_port: 0,
        published_target_ports: Vec::new(),
        worker_master_urls: Vec::new(),
        health_urls: Vec::new(),
        images: BTreeSet::new(),
    };
    for (name, service) in services {
        let name = name.as_str().expect("service name");
        let origin = format!("docker-compose.yml services.{name}");
        let mut env: Vec<String> = Vec::new();
        for file in strings(&service["env_file"], "env_file") {
            // The env file is git-ignored (it holds the token); its example is committed.
            let example = root.join(format!("{file}.example"));
            assert!(example.exists(), "{origin}: {} missing", example.display());
            env.extend(read_env_file(&example).into_iter().map(|(k, _)| k));
            // Commented-out variables in the example are offered to users too.
            env.extend(commented_env_names(&example));
        }
        match &service["environment"] {
            Value::Mapping(m) => env.extend(m.keys().filter_map(|k| k.as_str().map(str::to_owned))),
            Value::Sequence(items) => env.extend(items.iter().filter_map(|i| {
                i.as_str()
                    .map(|s| s.split('=').next().unwrap_or(s).to_owned())
            })),
            _ => {}
        }
        if let Some(image) = service["image"].as_str() {
            compose.images.insert(image.to_owned());
        }
        let argv = strings(&service["command"], &format!("{origin}.command"));
        assert!(!argv.is_empty(), "{origin}: give the full command");
        if argv[0] == "poms-master" && argv.get(1).map(String::as_str) == Some("serve") {
            compose.master_listen_port = port_of(
                flag_value(&argv, "--listen").unwrap_or_else(|| panic!("{origin}: no --listen")),
            );
            for port in strings(&service["ports"], "ports") {
                compose.published_target_ports.push(port_of(&port));
            }
            assert!(
                service["container_name"].is_null(),
                "{origin}: no container_name"
            );
        }
        if argv[0] == "poms-worker" {
            compose.worker_master_urls.push(
                flag_value(&argv, "--master")
                    .unwrap_or_else(|| panic!("{origin}: no --master"))
                    .to_owned(),
            );
            assert!(
                service["ports"].is_null() && service["container_name"].is_null(),
                "{origin}: a scalable service has neither ports nor container_name"
            );
            assert_eq!(
                service["depends_on"]["master"]["condition"].as_str(),
                Some("service_healthy"),
                "{origin}: workers wait for a healthy master"
            );
        }
        compose.invocations.push(Invocation {
            origin: format!("{origin}.command"),
            argv,
            env: env.clone(),
        });
        let test = strings(&service["healthcheck"]["test"], "healthcheck.test");
        if let Some((kind, probe)) = test.split_first() {
            assert_eq!(
                kind, "CMD",
                "{origin}: exec-form healthcheck (no shell in the image)"
            );
            if let Some(url) = flag_value(probe, "--master") {
                compose.health_urls.push(url.to_owned());
            }
            compose.invocations.push(Invocation {
                origin: format!("{origin}.healthcheck"),
                argv: probe.to_vec(),
                env: Vec::new(),
            });
        }
    }
    compose
}

/// `# NAME=value` lines of an env file: optional settings users may switch on.
fn commented_env_names(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .expect("env file")
        .lines()
        .filter_map(|l| l.trim().strip_prefix('#'))
        .map(str::trim)
        .filter_map(|l| l.split_once('=').map(|(k, _)| k))
        .filter(|k| {
            !k.is_empty()
                && k.chars()
                    .all(|c| c.is_ascii_uppercase() || c == '_' || c.is_ascii_digit())
        })
        .map(str::to_owned)
        .collect()
}

#[test]
fn compose_uses_only_existing_commands_flags_and_env_and_its_ports_agree() {
    let compose = compose();
    let mut helps = Helps::default();
    assert!(
        compose.invocations.len() >= 3,
        "master, its healthcheck and worker: {:?}",
        compose.invocations
    );
    for invocation in &compose.invocations {
        check(invocation, &mut helps);
    }
    let port = compose.master_listen_port;
    assert_eq!(port, 50051, "the documented port");
    assert_eq!(compose.published_target_ports, vec![port], "published port");
    assert!(!compose.worker_master_urls.is_empty());
    for url in &compose.worker_master_urls {
        assert_eq!(
            host_of(url),
            "master",
            "workers dial the master service: {url}"
        );
        assert_eq!(port_of(url), port, "worker URL {url}");
    }
    assert!(
        !compose.health_urls.is_empty(),
        "the master has a healthcheck"
    );
    for url in &compose.health_urls {
        assert_eq!(port_of(url), port, "healthcheck URL {url}");
    }
    assert_eq!(compose.images.len(), 1, "one image, both roles");
}

// ---------------------------------------------------------------------------------------
// deploy/k8s

fn k8s_dir() -> PathBuf {
    workspace_root().join("deploy").join("k8s")
}

fn manifests() -> BTreeMap<String, Vec<Value>> {
    let mut out = BTreeMap::new();
    for entry in std::fs::read_dir(k8s_dir()).expect("deploy/k8s") {
        let path = entry.expect("entry").path();
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default()
            .to_owned();
        if name.ends_with(".yaml") || name.ends_with(".yml") {
            out.insert(name, read_yaml_documents(&path));
        }
    }
    assert!(out.len() > 2, "manifests in deploy/k8s: {:?}", out.keys());
    out
}

fn kind_of(doc: &Value) -> &str {
    doc["kind"].as_str().unwrap_or_default()
}

fn name_of(doc: &Value) -> &str {
    doc["metadata"]["name"].as_str().unwrap_or_default()
}

#[test]
fn kubernetes_manifests_use_only_existing_commands_flags_and_env_and_ports_agree() {
    let manifests = manifests();
    let docs: Vec<(&str, &Value)> = manifests
        .iter()
        .filter(|(file, _)| file.as_str() != "kustomization.yaml")
        .flat_map(|(file, docs)| docs.iter().map(move |d| (file.as_str(), d)))
        .collect();
    let secrets: BTreeMap<&str, Vec<String>> = docs
        .iter()
        .filter(|(_, d)| kind_of(d) == "Secret")
        .map(|(_, d)| {
            let keys = ["stringData", "data"]
                .iter()
                .filter_map(|field| d[*field].as_mapping())
                .flat_map(|m| m.keys().filter_map(|k| k.as_str().map(str::to_owned)))
                .collect();
            (name_of(d), keys)
        })
        .collect();

    let mut helps = Helps::default();
    let mut master_ports = Vec::new(); // (listen port, containerPort by name)
    let mut worker_urls = Vec::new();
    let mut probe_ports = Vec::new();
    let mut images = BTreeSet::new();
    let mut checked = 0;
    for (file, doc) in &docs {
        let pod = match kind_of(doc) {
            "Deployment" | "StatefulSet" | "DaemonSet" | "Job" => &doc["spec"]["template"]["spec"],
            _ => continue,
        };
        let containers = ["initContainers", "containers"]
            .iter()
            .filter_map(|f| pod[*f].as_sequence())
            .flatten();
        for container in containers {
            let origin = format!(
                "deploy/k8s/{file} {} {}",
                name_of(doc),
                container["name"].as_str().unwrap_or("?")
            );
            if let Some(image) = container["image"].as_str() {
                images.insert(image.to_owned());
            }
            let mut argv = strings(&container["command"], "command");
            argv.extend(strings(&container["args"], "args"));
            assert!(!argv.is_empty(), "{origin}: give the full command");
            let mut env: Vec<String> = container["env"]
                .as_sequence()
                .into_iter()
                .flatten()
                .filter_map(|e| e["name"].as_str().map(str::to_owned))
                .collect();
            for from in container["envFrom"].as_sequence().into_iter().flatten() {
                let secret = from["secretRef"]["name"]
                    .as_str()
                    .unwrap_or_else(|| panic!("{origin}: envFrom other than a Secret"));
                let keys = secrets.get(secret).unwrap_or_else(|| {
                    panic!("{origin}: Secret {secret} has no example manifest in deploy/k8s")
                });
                env.extend(keys.iter().cloned());
            }
            let ports: BTreeMap<String, u16> = container["ports"]
                .as_sequence()
                .into_iter()
                .flatten()
                .map(|p| {
                    let port = p["containerPort"].as_u64().expect("containerPort") as u16;
                    (p["name"].as_str().unwrap_or_default().to_owned(), port)
                })
                .collect();
            if argv[0] == "poms-master" && argv.get(1).map(String::as_str) == Some("serve") {
                let listen = port_of(flag_value(&argv, "--listen").expect("--listen"));
                master_ports.push((listen, ports.clone()));
                assert!(
                    ports.values().any(|p| *p == listen),
                    "{origin}: containerPort {ports:?} is not the listen port {listen}"
                );
            }
            if argv[0] == "poms-worker" {
                worker_urls.push(flag_value(&argv, "--master").expect("--master").to_owned());
            }
            for probe in ["readinessProbe", "livenessProbe", "startupProbe"] {
                let probe_spec = &container[probe];
                if let Some(port) = probe_spec["grpc"]["port"].as_u64() {
                    probe_ports.push((origin.clone(), port as u16, ports.clone()));
                }
                let exec = strings(&probe_spec["exec"]["command"], "exec");
                if !exec.is_empty() {
                    check(
                        &Invocation {
                            origin: format!("{origin} {probe}"),
                            argv: exec,
                            env: Vec::new(),
                        },
                        &mut helps,
                    );
                }
            }
            check(&Invocation { origin, argv, env }, &mut helps);
            checked += 1;
        }
    }
    assert!(checked >= 2, "master and worker containers");
    assert_eq!(images.len(), 1, "one image, both roles: {images:?}");

    // Ports: master listen = Service targetPort; workers dial the Service's name and port.
    assert_eq!(master_ports.len(), 1, "one master container");
    let (listen, container_ports) = &master_ports[0];
    assert_eq!(*listen, 50051, "the documented port");
    let services: Vec<&Value> = docs
        .iter()
        .filter(|(_, d)| kind_of(d) == "Service")
        .map(|(_, d)| *d)
        .collect();
    let service = services
        .iter()
        .find(|s| s["metadata"]["name"].as_str() == Some("poms-master"))
        .expect("a Service poms-master");
    assert_eq!(
        service["spec"]["type"].as_str().unwrap_or("ClusterIP"),
        "ClusterIP"
    );
    let service_port = &service["spec"]["ports"][0];
    let target = match &service_port["targetPort"] {
        Value::Number(n) => n.as_u64().expect("port") as u16,
        Value::String(name) => *container_ports
            .get(name)
            .unwrap_or_else(|| panic!("targetPort {name} is no named containerPort")),
        Value::Null => service_port["port"].as_u64().expect("port") as u16,
        other => panic!("targetPort {other:?}"),
    };
    assert_eq!(target, *listen, "Service targetPort = master listen port");
    let port = service_port["port"].as_u64().expect("Service port") as u16;
    assert_eq!(
        port, *listen,
        "Service port = master listen port (= compose port)"
    );
    assert!(!worker_urls.is_empty());
    for url in &worker_urls {
        assert_eq!(
            host_of(url),
            name_of(service),
            "workers dial the Service: {url}"
        );
        assert_eq!(port_of(url), port, "worker URL {url}");
    }
    assert!(!probe_ports.is_empty(), "the master has gRPC health probes");
    for (origin, probe_port, _) in &probe_ports {
        assert_eq!(probe_port, listen, "{origin}: probe port");
    }

    // Same port and same image as the compose file.
    let compose = compose();
    assert_eq!(compose.master_listen_port, *listen, "compose and k8s ports");
    assert_eq!(compose.images, images, "compose and k8s image");
}

#[test]
fn kustomization_lists_every_manifest_but_the_example_secret() {
    let dir = k8s_dir();
    let docs = read_yaml_documents(&dir.join("kustomization.yaml"));
    let listed: BTreeSet<String> = strings(&docs[0]["resources"], "resources")
        .into_iter()
        .collect();
    let on_disk: BTreeSet<String> = manifests()
        .into_keys()
        .filter(|f| f != "kustomization.yaml" && !f.contains("example"))
        .collect();
    assert_eq!(listed, on_disk, "kustomization.yaml resources");
    let kinds: BTreeSet<String> = listed
        .iter()
        .flat_map(|f| read_yaml_documents(&dir.join(f)))
        .map(|d| kind_of(&d).to_owned())
        .collect();
    for kind in [
        "Deployment",
        "Service",
        "PersistentVolumeClaim",
        "HorizontalPodAutoscaler",
    ] {
        assert!(kinds.contains(kind), "no {kind} in {kinds:?}");
    }
    let example = read_yaml_documents(&dir.join("secret.example.yaml"));
    assert_eq!(kind_of(&example[0]), "Secret");
}

// ---------------------------------------------------------------------------------------
// deploy/Dockerfile

#[test]
fn dockerfile_copies_every_member_and_ships_both_binaries_as_non_root() {
    let root = workspace_root();
    let dockerfile =
        std::fs::read_to_string(root.join("deploy/Dockerfile")).expect("deploy/Dockerfile");
    let lines: Vec<&str> = dockerfile.lines().map(str::trim).collect();
    let workspace: Value = {
        let text = std::fs::read_to_string(root.join("Cargo.toml")).expect("Cargo.toml");
        let members = text
            .lines()
            .find_map(|l| l.trim().strip_prefix("members"))
            .and_then(|l| l.split_once('='))
            .map(|(_, v)| v.trim().to_owned())
            .expect("workspace members");
        // A TOML inline array of strings is also a YAML flow sequence.
        serde_norway::from_str(&members).expect("members list")
    };
    for member in strings(&workspace, "members") {
        for copy in [
            format!("COPY {member}/Cargo.toml {member}/Cargo.toml"),
            format!("COPY {member} {member}"),
        ] {
            assert!(lines.contains(&copy.as_str()), "Dockerfile lacks `{copy}`");
        }
    }
    let runtime = dockerfile
        .rsplit("\nFROM ")
        .next()
        .expect("a runtime stage");
    for bin in ["poms-master", "poms-worker"] {
        assert!(
            runtime
                .lines()
                .any(|l| l.starts_with("COPY --from=") && l.contains(bin)),
            "the runtime stage ships {bin}"
        );
    }
    let user = runtime
        .lines()
        .rev()
        .find_map(|l| l.strip_prefix("USER "))
        .expect("a USER in the runtime stage");
    let uid = user.split(':').next().unwrap_or(user);
    assert!(uid != "0" && uid != "root", "runs as non-root, not {user}");
    let ignore = std::fs::read_to_string(root.join(".dockerignore")).expect(".dockerignore");
    for excluded in ["target", ".git", "deploy/poms.env"] {
        assert!(
            ignore.lines().any(|l| l.trim() == excluded),
            ".dockerignore leaves out {excluded}"
        );
    }
}
