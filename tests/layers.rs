//! The crate's top-level modules depend on each other one way. Every `crate::…` path in `src/`
//! (outside comments), and every `super::…` path that climbs to the crate root, names the
//! top-level module it uses; the test fails on a circle between top-level modules (a module may
//! use itself) and on a use of `cli` or `viewer` from below them (they sit at the top: only `cli`
//! may use `viewer`). It prints the layer order, lowest first.

use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

/// The top-level modules `lib.rs` declares, in its order.
fn top_level_modules(src: &Path) -> Vec<String> {
    let lib = fs::read_to_string(src.join("lib.rs")).expect("src/lib.rs");
    strip_comments(&lib)
        .lines()
        .filter_map(|line| {
            let line = line.trim();
            let rest = line
                .strip_prefix("pub mod ")
                .or_else(|| line.strip_prefix("pub(crate) mod "))
                .or_else(|| line.strip_prefix("mod "))?;
            Some(rest.strip_suffix(';')?.trim().to_owned())
        })
        .collect()
}

/// Every `.rs` file of top-level module `name`, with its module path below the crate root
/// (`[name]` for `src/name.rs` and `src/name/mod.rs`, `[name, a]` for `src/name/a.rs`, …).
fn module_files(src: &Path, name: &str) -> Vec<(PathBuf, Vec<String>)> {
    let mut out = Vec::new();
    let file = src.join(format!("{name}.rs"));
    if file.is_file() {
        out.push((file, vec![name.to_owned()]));
    }
    let dir = src.join(name);
    if dir.is_dir() {
        collect(&dir, &[name.to_owned()], &mut out);
    }
    assert!(!out.is_empty(), "module {name} has no source file");
    out
}

fn collect(dir: &Path, path: &[String], out: &mut Vec<(PathBuf, Vec<String>)>) {
    let mut entries: Vec<_> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for entry in entries {
        let stem = entry.file_stem().unwrap().to_string_lossy().into_owned();
        if entry.is_dir() {
            let mut below = path.to_vec();
            below.push(stem);
            collect(&entry, &below, out);
        } else if entry.extension().is_some_and(|e| e == "rs") {
            let mut module = path.to_vec();
            if stem != "mod" {
                module.push(stem);
            }
            out.push((entry, module));
        }
    }
}

/// `text` without its comments (line, block, doc) and the contents of its strings and char
/// literals, so that neither a `//` nor a path inside a string counts.
fn strip_comments(text: &str) -> String {
    let c: Vec<char> = text.chars().collect();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < c.len() {
        match c[i] {
            '/' if c.get(i + 1) == Some(&'/') => {
                while i < c.len() && c[i] != '\n' {
                    i += 1;
                }
            }
            '/' if c.get(i + 1) == Some(&'*') => {
                let mut depth = 0;
                while i < c.len() {
                    if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                        depth += 1;
                        i += 2;
                    } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                        depth -= 1;
                        i += 2;
                        if depth == 0 {
                            break;
                        }
                    } else {
                        if c[i] == '\n' {
                            out.push('\n');
                        }
                        i += 1;
                    }
                }
            }
            '"' => {
                out.push('"');
                i += 1;
                while i < c.len() && c[i] != '"' {
                    if c[i] == '\\' {
                        i += 1;
                    }
                    i += 1;
                }
                out.push('"');
                i += 1;
            }
            // A char literal ('x', '\n', '"'), not a lifetime.
            '\'' if c.get(i + 1) == Some(&'\\') || c.get(i + 2) == Some(&'\'') => {
                let end = (i + 2..c.len())
                    .find(|&j| c[j] == '\'')
                    .unwrap_or(c.len() - 1);
                out.push_str("' '");
                i = end + 1;
            }
            ch => {
                out.push(ch);
                i += 1;
            }
        }
    }
    out
}

fn is_ident(ch: char) -> bool {
    ch.is_alphanumeric() || ch == '_'
}

/// The first segments of the paths that follow position `at` of `code`: one identifier, or each
/// item of a `{…}` group.
fn first_segments(code: &[char], at: usize) -> Vec<String> {
    let ident = |from: usize| -> String {
        code[from..]
            .iter()
            .take_while(|&&ch| is_ident(ch))
            .collect()
    };
    if code.get(at) != Some(&'{') {
        return vec![ident(at)];
    }
    let mut out = Vec::new();
    let (mut depth, mut item_start) = (0, true);
    for j in at..code.len() {
        match code[j] {
            '{' => {
                depth += 1;
                item_start = depth == 1;
            }
            '}' => {
                depth -= 1;
                if depth == 0 {
                    break;
                }
            }
            ',' if depth == 1 => item_start = true,
            ch if item_start && depth == 1 && is_ident(ch) => {
                out.push(ident(j));
                item_start = false;
            }
            _ => {}
        }
    }
    out
}

/// The top-level modules that one file of module path `module` uses.
fn uses(code: &str, module: &[String], modules: &BTreeSet<String>) -> BTreeSet<String> {
    let code: Vec<char> = code.chars().collect();
    let mut out = BTreeSet::new();
    let starts_path = |i: usize| i == 0 || !(is_ident(code[i - 1]) || code[i - 1] == ':');
    let at = |i: usize, word: &str| code[i..].iter().take(word.len()).copied().eq(word.chars());
    for i in 0..code.len() {
        if !starts_path(i) {
            continue;
        }
        let found = if at(i, "crate::") {
            first_segments(&code, i + "crate::".len())
        } else if at(i, "super::") {
            // A chain of `super::` as long as the module path climbs to the crate root.
            let mut j = i;
            let mut climbs = 0;
            while at(j, "super::") {
                j += "super::".len();
                climbs += 1;
            }
            if climbs == module.len() {
                first_segments(&code, j)
            } else {
                Vec::new()
            }
        } else {
            continue;
        };
        out.extend(found.into_iter().filter(|m| modules.contains(m)));
    }
    out.remove(&module[0]);
    out
}

/// Module → the other top-level modules it uses, from the files under `src`.
fn dependencies(src: &Path) -> BTreeMap<String, BTreeSet<String>> {
    let names = top_level_modules(src);
    let modules: BTreeSet<String> = names.iter().cloned().collect();
    names
        .iter()
        .map(|name| {
            let mut deps = BTreeSet::new();
            for (file, module) in module_files(src, name) {
                let text = fs::read_to_string(&file).unwrap();
                deps.extend(uses(&strip_comments(&text), &module, &modules));
            }
            (name.clone(), deps)
        })
        .collect()
}

/// A circle through `graph`, if there is one, as the modules along it (the first repeated at
/// the end).
fn find_circle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        done: &mut BTreeSet<String>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        if let Some(at) = stack.iter().position(|n| n == node) {
            let mut circle = stack[at..].to_vec();
            circle.push(node.to_owned());
            return Some(circle);
        }
        if done.contains(node) {
            return None;
        }
        stack.push(node.to_owned());
        for next in &graph[node] {
            if let Some(circle) = visit(next, graph, done, stack) {
                return Some(circle);
            }
        }
        stack.pop();
        done.insert(node.to_owned());
        None
    }
    let mut done = BTreeSet::new();
    graph
        .keys()
        .find_map(|node| visit(node, graph, &mut done, &mut Vec::new()))
}

/// The modules in layers, lowest first: each uses only modules of the layers below it.
fn layers(graph: &BTreeMap<String, BTreeSet<String>>) -> Vec<Vec<String>> {
    let mut placed = BTreeSet::new();
    let mut out = Vec::new();
    while placed.len() < graph.len() {
        let layer: Vec<String> = graph
            .iter()
            .filter(|(m, deps)| !placed.contains(*m) && deps.is_subset(&placed))
            .map(|(m, _)| m.clone())
            .collect();
        assert!(!layer.is_empty(), "no layer order: a circle is left");
        placed.extend(layer.iter().cloned());
        out.push(layer);
    }
    out
}

#[test]
fn top_level_modules_depend_on_each_other_one_way() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let graph = dependencies(&src);
    assert!(graph.len() > 10, "found only {:?}", graph.keys());
    if let Some(circle) = find_circle(&graph) {
        panic!(
            "the modules use each other in a circle: {}",
            circle.join(" → ")
        );
    }
    for (module, deps) in &graph {
        assert!(!deps.contains("cli"), "{module} uses cli, the top layer");
        assert!(
            module == "cli" || !deps.contains("viewer"),
            "{module} uses viewer, which only cli may use"
        );
    }
    let order = layers(&graph);
    let line: Vec<String> = order.iter().map(|layer| layer.join(", ")).collect();
    println!("layers, lowest first: {}", line.join("  <  "));
}

#[test]
fn the_scan_sees_grouped_imports_and_climbs_and_skips_comments() {
    let modules: BTreeSet<String> = ["model", "sim", "track", "gpu"].map(String::from).into();
    let code = strip_comments(
        "use crate::{model::State, sim::{self, Referee}};\n\
         // use crate::gpu::GpuContext;\n\
         let s = \"crate::gpu // not code\"; let c = '\"';\n\
         fn f() { super::super::track::Track::resolve(\"x\") }\n",
    );
    let found = uses(&code, &["sim".into(), "metrics".into()], &modules);
    assert_eq!(
        found,
        ["model", "track"].map(String::from).into(),
        "from {code}"
    );
    let graph: BTreeMap<String, BTreeSet<String>> =
        [("a", vec!["b"]), ("b", vec!["c"]), ("c", vec!["a"])]
            .into_iter()
            .map(|(m, d)| (m.to_owned(), d.into_iter().map(String::from).collect()))
            .collect();
    assert_eq!(find_circle(&graph).unwrap().len(), 4);
}
