//! The dependency invariants of docs/ARCHITECTURE.md, checked: `cargo metadata` is read and every arrow between
//! workspace crates, every direct external dependency of the crates that list theirs, and the normal-dependency
//! closure of the crates that must not reach burn are compared with the table [`RULES`]. Each failure names the
//! arrow and the invariant that forbids it. A new workspace crate fails the test until it has its row.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// The section of docs/ARCHITECTURE.md that states the arrows.
const DIRECTION: &str = "docs/ARCHITECTURE.md, \"Dependency direction\"";

/// One row per workspace crate (planned ones included, so that they are placed before they are written).
#[derive(Debug, Clone, Copy)]
struct Rule {
    /// The crate.
    name: &'static str,
    /// The workspace crates it may depend on (normal dependencies); [`ANY`]: any.
    workspace: &'static [&'static str],
    /// `Some`: the only direct external normal dependencies it may have; `None`: any.
    external: Option<&'static [&'static str]>,
    /// External dependencies it may have only as optional ones (behind a feature).
    optional: &'static [&'static str],
    /// The place in docs/ARCHITECTURE.md that lists its external dependencies.
    external_invariant: &'static str,
    /// Whether a package named `burn*` is forbidden in its normal-dependency closure.
    no_burn: bool,
    /// Whether other crates may depend on it only as a dev-dependency.
    dev_only: bool,
}

impl Rule {
    /// A crate that may depend on the workspace crates `workspace`, on any external crate, and on burn.
    const fn new(name: &'static str, workspace: &'static [&'static str]) -> Self {
        let (external, optional, external_invariant) = (None, &[] as &[&str], DIRECTION);
        Self { name, workspace, external, optional, external_invariant, no_burn: false, dev_only: false }
    }

    /// Its direct external normal dependencies are `required` (in any form) and `optional` (behind a feature
    /// only), as `invariant` of docs/ARCHITECTURE.md lists them.
    const fn external(
        mut self,
        invariant: &'static str,
        required: &'static [&'static str],
        optional: &'static [&'static str],
    ) -> Self {
        (self.external, self.optional, self.external_invariant) = (Some(required), optional, invariant);
        self
    }

    /// burn must not be in its normal-dependency closure.
    const fn no_burn(mut self) -> Self {
        self.no_burn = true;
        self
    }

    /// Other crates may name it only as a dev-dependency.
    const fn dev_only(mut self) -> Self {
        self.dev_only = true;
        self
    }

    fn allows(&self, dep: &str) -> bool {
        self.workspace.iter().any(|w| *w == dep || *w == ANY[0])
    }

    /// What docs/ARCHITECTURE.md allows this crate, for failure messages.
    fn arrows(&self) -> String {
        match self.workspace {
            [] => format!("{} depends on no workspace crate", self.name),
            w if w == ANY => format!("{} -> any", self.name),
            w => format!("{} -> {{{}}} only", self.name, w.join(", ")),
        }
    }

    fn externals(&self) -> String {
        let required = self.external.unwrap_or_default().join(", ");
        match self.optional {
            [] => format!("{}'s normal dependencies are {required} only", self.name),
            o => format!("{}'s normal dependencies are {required}, plus {} behind features", self.name, o.join(", ")),
        }
    }
}

/// "Any workspace crate".
const ANY: &[&str] = &["*"];

/// The paragraphs of docs/ARCHITECTURE.md that list a crate's external dependencies.
const GEOM: &str = "docs/ARCHITECTURE.md, vfield-geom's Architecture Invariant";
const IO: &str = "docs/ARCHITECTURE.md, crashd-io's Architecture Invariant";

/// The table: adding a crate (or a case) is one line.
#[rustfmt::skip]
const RULES: &[Rule] = &[
    Rule::new("vfield-geom", &[]).external(GEOM, &["nalgebra", "kiddo"], &["serde", "rayon"]).no_burn(),
    Rule::new("crashd-io", &["vfield-geom"]).external(IO, &["nalgebra", "rayon", "thiserror", "serde", "serde_json", "bytemuck"], &[])
        .no_burn(),
    Rule::new("vfield-sim", &["vfield-geom", "crashd-io"]).no_burn(),
    Rule::new("vfield-eval", &["vfield-geom", "crashd-io"]).no_burn(),
    Rule::new("vfield-bank", &["vfield-geom"]).no_burn(),
    Rule::new("vfield-viz", &["vfield-geom", "crashd-io"]).no_burn(),
    Rule::new("vfield-detect", &["vfield-geom", "crashd-io", "vfield-eval", "vfield-bank"]),
    Rule::new("vfield-core", &["vfield-geom", "crashd-io", "vfield-eval", "vfield-bank", "vfield-detect"]),
    Rule::new("vfield-bench", &[]).dev_only(),
    Rule::new("vfield-cli", ANY),
    Rule::new("xtask", &[]).external(DIRECTION, &["anyhow", "serde_json"], &[]),
];

/// A dependency as a manifest (`packages[].dependencies`) or the resolve graph names it.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct Dep {
    /// Package name.
    name: String,
    /// `None` for a normal dependency, else `dev` or `build`.
    kind: Option<String>,
    /// Behind a feature (manifest only).
    optional: bool,
    /// Whether the manifest names it (else it is an edge of the resolve graph, where features are unified).
    manifest: bool,
}

/// The workspace of a `cargo metadata --format-version 1` document.
#[derive(Debug, Default)]
struct Workspace {
    /// Workspace crates by name, with their manifest dependencies and their resolve-graph edges.
    crates: BTreeMap<String, Vec<Dep>>,
    /// Package names by id, every package.
    names: BTreeMap<String, String>,
    /// Normal edges of the resolve graph, every package: id -> ids.
    normal: BTreeMap<String, Vec<String>>,
    /// Workspace crate ids by name.
    ids: BTreeMap<String, String>,
}

fn field<'a>(v: &'a Value, key: &str) -> Result<&'a Value, String> {
    v.get(key).ok_or_else(|| format!("cargo metadata: no {key:?} in {}", short(v)))
}

fn text<'a>(v: &'a Value, key: &str) -> Result<&'a str, String> {
    field(v, key)?.as_str().ok_or_else(|| format!("cargo metadata: {key:?} is not a string in {}", short(v)))
}

fn list<'a>(v: &'a Value, key: &str) -> Result<&'a [Value], String> {
    field(v, key)?.as_array().map(Vec::as_slice).ok_or_else(|| format!("cargo metadata: {key:?} is not a list"))
}

fn short(v: &Value) -> String {
    v.to_string().chars().take(120).collect()
}

impl Workspace {
    fn parse(meta: &Value) -> Result<Self, String> {
        let mut ws = Self::default();
        let members: BTreeSet<&str> = list(meta, "workspace_members")?.iter().filter_map(Value::as_str).collect();
        for p in list(meta, "packages")? {
            let (id, name) = (text(p, "id")?, text(p, "name")?);
            ws.names.insert(id.to_string(), name.to_string());
            if members.contains(id) {
                ws.ids.insert(name.to_string(), id.to_string());
                let mut deps = Vec::new();
                for d in list(p, "dependencies")? {
                    let kind = field(d, "kind")?.as_str().map(str::to_string);
                    let optional = field(d, "optional")?.as_bool().unwrap_or(false);
                    deps.push(Dep { name: text(d, "name")?.to_string(), kind, optional, manifest: true });
                }
                ws.crates.insert(name.to_string(), deps);
            }
        }
        for node in list(field(meta, "resolve")?, "nodes")? {
            let id = text(node, "id")?;
            for d in list(node, "deps")? {
                let to = text(d, "pkg")?;
                for k in list(d, "dep_kinds")? {
                    let kind = field(k, "kind")?.as_str().map(str::to_string);
                    if kind.is_none() {
                        ws.normal.entry(id.to_string()).or_default().push(to.to_string());
                    }
                    if let (Some(from), Some(name)) = (ws.names.get(id), ws.names.get(to))
                        && members.contains(id)
                    {
                        let dep = Dep { name: name.clone(), kind, optional: false, manifest: false };
                        ws.crates.entry(from.clone()).or_default().push(dep);
                    }
                }
            }
        }
        Ok(ws)
    }

    /// The workspace crates that `name` depends on (manifest or resolve graph), with `keep` deciding the kinds.
    fn workspace_deps(&self, name: &str, keep: impl Fn(&Dep) -> bool) -> BTreeSet<&str> {
        let deps = self.crates.get(name).into_iter().flatten();
        deps.filter(|d| keep(d) && self.crates.contains_key(&d.name)).map(|d| d.name.as_str()).collect()
    }

    /// The shortest chain of normal edges from the crate `from` to a package whose name starts with `prefix`.
    fn path_to(&self, from: &str, prefix: &str) -> Option<Vec<String>> {
        let start = self.ids.get(from)?;
        let mut parent: BTreeMap<&str, &str> = BTreeMap::new();
        let mut queue = VecDeque::from([start.as_str()]);
        while let Some(id) = queue.pop_front() {
            for next in self.normal.get(id).into_iter().flatten() {
                if next == start || parent.contains_key(next.as_str()) {
                    continue;
                }
                parent.insert(next, id);
                if self.names.get(next).is_some_and(|n| n.starts_with(prefix)) {
                    let mut chain = vec![next.as_str()];
                    while let Some(&p) = chain.last().and_then(|last| parent.get(last)) {
                        chain.push(p);
                    }
                    return Some(chain.iter().rev().filter_map(|id| self.names.get(*id).cloned()).collect());
                }
                queue.push_back(next);
            }
        }
        None
    }
}

/// Every arrow of `meta` that `rules` forbid, one message each, naming the arrow and the invariant.
fn violations(meta: &Value, rules: &[Rule]) -> Result<Vec<String>, String> {
    let ws = Workspace::parse(meta)?;
    let mut out = Vec::new();
    for (name, deps) in &ws.crates {
        let Some(rule) = rules.iter().find(|r| r.name == name) else {
            out.push(format!("{name}: no row in xtask/tests/architecture.rs: place it in {DIRECTION} and add its row"));
            continue;
        };
        for dep in ws.workspace_deps(name, |d| d.kind.is_none()) {
            if !rule.allows(dep) {
                out.push(format!("{name} -> {dep}: forbidden by {DIRECTION}: {}", rule.arrows()));
            }
        }
        if let Some(allowed) = rule.external {
            let manifest = deps.iter().filter(|d| d.manifest && d.kind.is_none() && !ws.crates.contains_key(&d.name));
            for d in manifest.collect::<BTreeSet<_>>() {
                let (dep, place, says) = (d.name.as_str(), rule.external_invariant, rule.externals());
                if rule.optional.contains(&dep) && !d.optional {
                    out.push(format!("{name} -> {dep}: not optional, but {place} says: {says}"));
                } else if !allowed.contains(&dep) && !rule.optional.contains(&dep) {
                    out.push(format!("{name} -> {dep}: forbidden by {place}: {says}"));
                }
            }
        }
        if rule.no_burn
            && let Some(chain) = ws.path_to(name, "burn")
        {
            let chain = chain.join(" -> ");
            out.push(format!("{chain}: forbidden by {DIRECTION}: burn only in vfield-detect and the crates above it"));
        }
        if rule.dev_only {
            let non_dev =
                |c: &&String| ws.workspace_deps(c, |d| d.kind.as_deref() != Some("dev")).contains(name.as_str());
            for from in ws.crates.keys().filter(non_dev) {
                out.push(format!("{from} -> {name}: forbidden by {DIRECTION}: {name} is only ever a dev-dependency"));
            }
        }
    }
    Ok(out)
}

/// `cargo metadata` of this workspace (run in its root, the parent of xtask's manifest directory).
fn cargo_metadata() -> Result<Value, String> {
    // The runtime directory first: a test binary reused from a clone at another path has that path built in.
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR")
        .map_or_else(|| std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")), std::path::PathBuf::from);
    let root = manifest.parent().unwrap_or(Path::new("."));
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(&cargo)
        .args(["metadata", "--format-version", "1"])
        .current_dir(root)
        .output()
        .map_err(|e| format!("cannot run {cargo:?} metadata in {}: {e}", root.display()))?;
    if !out.status.success() {
        return Err(format!("cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr)));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("cargo metadata printed no JSON: {e}"))
}

#[test]
fn the_workspace_keeps_the_dependency_direction() {
    let meta = cargo_metadata().unwrap();
    let found = violations(&meta, RULES).unwrap();
    assert!(found.is_empty(), "arrows that docs/ARCHITECTURE.md does not allow:\n  {}", found.join("\n  "));
    // The table covers the crates that exist, and the check saw them.
    let ws = Workspace::parse(&meta).unwrap();
    for must in ["vfield-geom", "crashd-io", "vfield-eval", "vfield-sim", "xtask"] {
        assert!(ws.crates.contains_key(must), "{must} missing from cargo metadata");
    }
    assert!(ws.crates["vfield-geom"].iter().any(|d| d.name == "nalgebra"), "manifest dependencies not parsed");
}

/// A manifest dependency of a hand-written workspace: `(name, kind, optional)`.
type FakeDep<'a> = (&'a str, Option<&'a str>, bool);

/// A hand-written `cargo metadata` document: `crates` are workspace members with their dependencies (each also an
/// edge of the resolve graph), `external` the other packages with their normal dependencies.
fn fake_metadata(crates: &[(&str, &[FakeDep<'_>])], external: &[(&str, &[&str])]) -> Value {
    let id = |n: &str| format!("{n}#0.1.0");
    let dep = |(n, kind, optional): &FakeDep<'_>| serde_json::json!({ "name": n, "kind": kind, "optional": optional });
    let mut packages = Vec::new();
    let mut nodes = Vec::new();
    for (name, deps) in crates {
        let manifest: Vec<Value> = deps.iter().map(dep).collect();
        packages.push(serde_json::json!({ "id": id(name), "name": name, "dependencies": manifest }));
        let edges: Vec<Value> = deps
            .iter()
            .map(|(n, kind, _)| serde_json::json!({ "pkg": id(n), "dep_kinds": [{ "kind": kind, "target": null }] }))
            .collect();
        nodes.push(serde_json::json!({ "id": id(name), "deps": edges }));
    }
    for (name, deps) in external {
        packages.push(serde_json::json!({ "id": id(name), "name": name, "dependencies": [] }));
        let edges: Vec<Value> =
            deps.iter().map(|n| serde_json::json!({ "pkg": id(n), "dep_kinds": [{ "kind": null }] })).collect();
        nodes.push(serde_json::json!({ "id": id(name), "deps": edges }));
    }
    serde_json::json!({
        "workspace_members": crates.iter().map(|(n, _)| id(n)).collect::<Vec<_>>(),
        "packages": packages,
        "resolve": { "nodes": nodes },
    })
}

#[test]
fn the_checker_fails_on_forbidden_arrows() {
    let meta = fake_metadata(
        &[
            ("vfield-geom", &[("nalgebra", None, false), ("kiddo", None, false), ("rayon", None, false)]),
            (
                "crashd-io",
                &[("vfield-geom", None, false), ("vfield-eval", None, false), ("tempfile", Some("dev"), false)],
            ),
            ("vfield-eval", &[("vfield-geom", None, false), ("crashd-io", None, false), ("helper", None, false)]),
            ("vfield-sim", &[("vfield-bench", None, false)]),
            ("vfield-bench", &[]),
            ("vfield-toy", &[]),
            ("xtask", &[("anyhow", None, false), ("toml", None, false), ("serde_json", Some("dev"), false)]),
        ],
        &[
            ("nalgebra", &[]),
            ("kiddo", &[]),
            ("rayon", &[]),
            ("tempfile", &[]),
            ("helper", &["burn-core"]),
            ("burn-core", &[]),
            ("anyhow", &[]),
            ("serde_json", &[]),
            ("toml", &[]),
        ],
    );
    let found = violations(&meta, RULES).unwrap();
    let by = |arrow: &str, says: &str| format!("{arrow}: forbidden by {DIRECTION}: {says}");
    let expect = [
        by("crashd-io -> vfield-eval", "crashd-io -> {vfield-geom} only"),
        by("crashd-io -> vfield-eval -> helper -> burn-core", "burn only in vfield-detect and the crates above it"),
        by("vfield-eval -> helper -> burn-core", "burn only in vfield-detect and the crates above it"),
        format!(
            "vfield-geom -> rayon: not optional, but {GEOM} says: vfield-geom's normal dependencies are nalgebra, kiddo"
        ),
        by("vfield-sim -> vfield-bench", "vfield-sim -> {vfield-geom, crashd-io} only"),
        by("vfield-sim -> vfield-bench", "vfield-bench is only ever a dev-dependency"),
        "vfield-toy: no row in xtask/tests/architecture.rs".to_string(),
        by("xtask -> toml", "xtask's normal dependencies are anyhow, serde_json only"),
    ];
    for e in &expect {
        assert!(found.iter().any(|f| f.starts_with(e.as_str())), "no violation starting {e:?} in {found:#?}");
    }
    assert_eq!(found.len(), expect.len(), "{found:#?}");
    // The dev-dependency of crashd-io is no arrow; a clean workspace has no violation.
    let clean = fake_metadata(
        &[
            ("vfield-geom", &[("nalgebra", None, false), ("rayon", None, true)]),
            ("crashd-io", &[("vfield-geom", None, false)]),
        ],
        &[("nalgebra", &[]), ("rayon", &[])],
    );
    assert_eq!(violations(&clean, RULES).unwrap(), Vec::<String>::new());
}
