"""No Rust file of the project depends on itself through a cycle (issue 29); tools/module_cycles.py finds them."""

from pathlib import Path

import pytest

import module_cycles
from module_cycles import cycles, graph, tokens

REPO = Path(__file__).resolve().parents[2]


def crate(tmp_path: Path, files: dict[str, str]) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    (tmp_path / "Cargo.toml").write_text("[package]\nname = \"t\"\n")
    for name, text in files.items():
        path = tmp_path / "src" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


@pytest.fixture(scope="module")
def project():
    return graph(REPO)


def test_the_project_has_no_import_cycle(project):
    found = cycles(project)
    assert found == [], "import cycles between files: " + "; ".join(" <-> ".join(c) for c in found)


def test_the_project_graph_sees_the_modules_and_their_uses(project):
    edges = project
    # declarations, re-exports followed to the defining file, and a use through a parent's `pub use`
    assert "src/cli/mod.rs" in edges["src/main.rs"]
    assert "crates/nsdp-geom/src/mesh.rs" in edges["crates/nsdp-geom/src/lib.rs"]
    assert "src/handles/rotation.rs" in edges["src/keyframes.rs"]
    assert len(edges) > 80


def test_a_child_using_its_parent_is_a_cycle(tmp_path):
    root = crate(tmp_path, {
        "lib.rs": "mod cli;\n",
        "cli/mod.rs": "mod run;\npub struct Args;\npub fn go() { run::run() }\n",
        "cli/run.rs": "use super::Args;\npub fn run() {}\n",
    })
    assert cycles(graph(root)) == [["src/cli/mod.rs", "src/cli/run.rs"]]


def test_paths_in_code_count_as_uses(tmp_path):
    root = crate(tmp_path, {
        "lib.rs": "mod a;\nmod b;\n",
        "a.rs": "pub fn f() { crate::b::g() }\n",
        "b.rs": "pub fn g() { let s = \"crate::a::f\"; /* crate::a::f */ }\npub fn h() { super::a::f() }\n",
    })
    assert cycles(graph(root)) == [["src/a.rs", "src/b.rs"]]


def test_a_reexport_is_followed_to_the_file_that_defines_the_item(tmp_path):
    root = crate(tmp_path / "a", {
        "lib.rs": "mod point;\nmod mesh;\npub use point::Point;\npub use mesh::Mesh;\n",
        "point.rs": "pub type Point = [f32; 3];\n",
        "mesh.rs": "use crate::Point;\npub struct Mesh(Vec<Point>);\n",
    })
    assert cycles(graph(root)) == []
    # defined in the root itself, the same use is a cycle
    root = crate(tmp_path / "b", {
        "lib.rs": "mod mesh;\npub use mesh::Mesh;\npub type Point = [f32; 3];\n",
        "mesh.rs": "use crate::Point;\npub struct Mesh(Vec<Point>);\n",
    })
    assert cycles(graph(root)) == [["src/lib.rs", "src/mesh.rs"]]


def test_siblings_sharing_a_third_module_are_no_cycle(tmp_path):
    root = crate(tmp_path, {
        "main.rs": "mod cli;\n",
        "cli/mod.rs": "mod args;\nmod run;\npub use args::Args;\npub fn go(a: Args) { run::run(a) }\n",
        "cli/args.rs": "pub struct Args;\n",
        "cli/run.rs": "use super::args::Args;\nuse super::Args as Same;\npub fn run(_: Args) {}\n",
    })
    assert cycles(graph(root)) == []
    assert graph(root)["src/cli/run.rs"] == {"src/cli/args.rs"}


def test_unit_test_modules_are_left_out(tmp_path):
    root = crate(tmp_path, {
        "lib.rs": "mod a;\npub fn f() {}\n",
        "a.rs": "pub fn g() {}\n#[cfg(test)]\nmod tests {\n    use super::*;\n    use crate::f;\n}\n"
                "#[cfg(test)]\nmod more;\n",
        "a/more.rs": "use crate::f;\n",
    })
    assert cycles(graph(root)) == []


def test_globs_and_inline_modules(tmp_path):
    root = crate(tmp_path, {
        "lib.rs": "mod a;\nmod b;\n",
        "a.rs": "mod inner {\n    pub fn x() { super::super::b::y() }\n}\n",
        "b.rs": "use crate::a::*;\npub fn y() {}\n",
    })
    assert cycles(graph(root)) == [["src/a.rs", "src/b.rs"]]


def test_tokens_skip_literals_lifetimes_and_comments():
    text = "fn f<'a>(x: &'a str) -> char { let c = '\\''; let r = r#\"a \"}\" b\"#; /* { /* } */ */ 'x' } // {"
    toks = tokens(text)
    assert toks.count("{") == toks.count("}") == 1
    assert toks[:5] == ["fn", "f", "<", ">", "("] and "str" in toks and "char" in toks
    assert toks.count('"') == 3


def test_the_script_exits_1_on_a_cycle(tmp_path, monkeypatch, capsys):
    root = crate(tmp_path, {"lib.rs": "mod a;\nmod b;\n", "a.rs": "use crate::b::Y;\npub struct X;\n",
                            "b.rs": "use crate::a::X;\npub struct Y;\n"})
    monkeypatch.setattr(module_cycles, "REPO", root)
    monkeypatch.setattr(module_cycles, "graph", lambda: graph(root))
    monkeypatch.setattr("sys.argv", ["module_cycles.py"])
    assert module_cycles.main() == 1
    assert "cycle: src/a.rs <-> src/b.rs" in capsys.readouterr().out
