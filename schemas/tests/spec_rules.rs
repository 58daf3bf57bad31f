//! Every sweep-spec rule, with the field it names and the reason it gives; and a property test that
//! the parsers never panic on arbitrary input.

use faultgrid_schemas::sweep::{SpecError, SweepSpec};
use proptest::prelude::*;

const BASE: &str = r#"
name = "t"
suites = ["libero_spatial"]
tasks = "all"
episodes = 5
joints = [0, 1]
faults = [{ kind = "none" }, { kind = "lock" }, { kind = "range", ratio = [0.05] }, { kind = "friction", scale = [150] }]
backbones = ["scripted"]
calibrators = ["none", "cik"]
"#;

/// Replaces the line starting with `key =` in BASE (or appends it).
fn with(key: &str, value: &str) -> String {
    let mut out = String::new();
    let mut replaced = false;
    for line in BASE.lines() {
        if line.starts_with(&format!("{key} =")) {
            if !value.is_empty() {
                out.push_str(&format!("{key} = {value}\n"));
            }
            replaced = true;
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    if !replaced {
        out.push_str(&format!("{key} = {value}\n"));
    }
    out
}

fn issues(toml: &str) -> Vec<(String, String)> {
    match SweepSpec::from_toml_str(toml) {
        Ok(_) => vec![],
        Err(e) => e
            .issues()
            .into_iter()
            .map(|i| (i.field, i.reason))
            .collect(),
    }
}

#[test]
fn base_is_valid() {
    SweepSpec::from_toml_str(BASE).unwrap();
}

#[test]
fn each_rule_names_its_field_and_reason() {
    let cases: &[(&str, &str, &str, &str)] = &[
        ("name", "\"\"", "name", "must not be empty"),
        ("name", "\"a b\"", "name", "may contain only letters"),
        (
            "name",
            &format!("\"{}\"", "x".repeat(101)),
            "name",
            "at most 100 characters",
        ),
        ("suites", "[]", "suites", "at least one suite"),
        (
            "suites",
            "[\"libero_goal\", \"libero_goal\"]",
            "suites[1]",
            "lists `libero_goal` twice",
        ),
        (
            "suites",
            "[\"libero_foo\"]",
            "suites",
            "unknown suite `libero_foo`",
        ),
        ("tasks", "[]", "tasks", "at least one task index"),
        ("tasks", "[1, 1]", "tasks[1]", "lists task 1 twice"),
        (
            "tasks",
            "[10]",
            "tasks[0]",
            "out of range for libero_spatial, which has tasks 0..9",
        ),
        (
            "tasks",
            "\"some\"",
            "tasks",
            "\"all\" or a list of task indices",
        ),
        ("episodes", "0", "episodes", "at least 1"),
        ("episodes", "51", "episodes", "LIBERO ships 50 init states"),
        ("episodes", "-1", "episodes", "negative: at least 1 episode"),
        (
            "episodes",
            "\"ten\"",
            "episodes",
            "an episode count (1..=50) or a stopping rule",
        ),
        (
            "episodes",
            "{ max = 60, ci_halfwidth = 0.1 }",
            "episodes.max",
            "at most 50",
        ),
        (
            "episodes",
            "{ max = 50 }",
            "episodes",
            "needs ci_halfwidth or versus_fault_free",
        ),
        (
            "episodes",
            "{ max = 50, ci_halfwidth = 0.1, versus_fault_free = 0.1 }",
            "episodes",
            "not both",
        ),
        (
            "episodes",
            "{ max = 20, min = 30, ci_halfwidth = 0.1 }",
            "episodes.min",
            "from 1 to max (20)",
        ),
        (
            "episodes",
            "{ max = 50, ci_halfwidth = 0.7 }",
            "episodes.ci_halfwidth",
            "at most 0.5",
        ),
        (
            "episodes",
            "{ max = 50, versus_fault_free = 0 }",
            "episodes.versus_fault_free",
            "above 0 and below 1",
        ),
        (
            "episodes",
            "{ max = 50, ci_halfwidth = 0.1, alpha = 0.5 }",
            "episodes.alpha",
            "at most 0.2",
        ),
        (
            "episodes",
            "{ max = 50, halfwidth = 0.1 }",
            "episodes.halfwidth",
            "unknown field `halfwidth`",
        ),
        (
            "joints",
            "[7]",
            "joints[0]",
            "the Panda's arm joints are 0..6",
        ),
        ("joints", "[2, 2]", "joints[1]", "lists joint 2 twice"),
        (
            "joints",
            "[]",
            "joints",
            "when a fault other than `none` is listed",
        ),
        ("faults", "[]", "faults", "at least one fault axis"),
        (
            "faults",
            "[{ kind = \"lock\" }, { kind = \"lock\" }]",
            "faults[1]",
            "already listed at faults[0]",
        ),
        (
            "faults",
            "[{ kind = \"range\", ratio = [] }]",
            "faults[0].ratio",
            "at least one value",
        ),
        (
            "faults",
            "[{ kind = \"range\", ratio = [0.0] }]",
            "faults[0].ratio[0]",
            "(0, 1]",
        ),
        (
            "faults",
            "[{ kind = \"range\", ratio = [1.5] }]",
            "faults[0].ratio[0]",
            "(0, 1]",
        ),
        (
            "faults",
            "[{ kind = \"range\", ratio = [0.5, 0.5] }]",
            "faults[0].ratio[1]",
            "lists 0.5 twice",
        ),
        (
            "faults",
            "[{ kind = \"friction\", scale = [-1] }]",
            "faults[0].scale[0]",
            "finite and >= 0",
        ),
        (
            "faults",
            "[{ kind = \"friction\", scale = [nan] }]",
            "faults[0].scale[0]",
            "finite and >= 0",
        ),
        (
            "faults",
            "[{ kind = \"stuck\" }]",
            "faults[0].kind",
            "unknown variant `stuck`",
        ),
        (
            "faults",
            "[{ kind = \"range\" }]",
            "faults[0]",
            "missing field `ratio`",
        ),
        (
            "faults",
            "[{ kind = \"lock\", ratio = 1 }]",
            "faults[0]",
            "unknown field `ratio`",
        ),
        ("backbones", "[]", "backbones", "at least one backbone"),
        (
            "backbones",
            "[\"a b\"]",
            "backbones[0]",
            "not a backbone name",
        ),
        (
            "backbones",
            "[\"x\", \"x\"]",
            "backbones[1]",
            "lists `x` twice",
        ),
        (
            "calibrators",
            "[]",
            "calibrators",
            "at least one calibrator",
        ),
        (
            "calibrators",
            "[\"magic\"]",
            "calibrators[0]",
            "unknown calibrator `magic`: calibrators are none, cik, jparc, jparc:PATH",
        ),
        (
            "calibrators",
            "[\"none\", \"none\"]",
            "calibrators[1]",
            "lists `none` twice",
        ),
        ("shard_size", "0", "shard_size", "at least 1"),
        ("shard_size", "65", "shard_size", "at most 64"),
        (
            "backbone_config",
            "{ pi05 = \"abc\" }",
            "backbone_config.pi05",
            "not listed in backbones",
        ),
        (
            "calibrator_checkpoint",
            "{ jparc = \"abc\" }",
            "calibrator_checkpoint.jparc",
            "not listed in calibrators",
        ),
        (
            "calibrator_checkpoint",
            "{ cik = \"\" }",
            "calibrator_checkpoint.cik",
            "1 to 200 characters",
        ),
        ("colour", "\"red\"", "colour", "unknown field `colour`"),
        ("seed", "\"zero\"", "seed", "invalid type"),
    ];
    for (key, value, field, needle) in cases {
        let found = issues(&with(key, value));
        assert!(
            found.iter().any(|(f, r)| f == field && r.contains(needle)),
            "{key} = {value}: expected `{field}: ...{needle}...`, got {found:?}"
        );
    }
}

#[test]
fn comparing_with_the_fault_free_twin_needs_a_fault_free_cell() {
    let adaptive = with("episodes", "{ max = 50, versus_fault_free = 0.1 }");
    assert_eq!(issues(&adaptive), vec![], "BASE has {{ kind = \"none\" }}");
    let no_twin = adaptive.replace("{ kind = \"none\" }, ", "");
    let found = issues(&no_twin);
    assert!(
        found.iter().any(
            |(f, r)| f == "episodes.versus_fault_free" && r.contains("add { kind = \"none\" }")
        ),
        "{found:?}"
    );
    let spec =
        SweepSpec::from_toml_str(&with("episodes", "{ max = 30, ci_halfwidth = 0.15 }")).unwrap();
    assert_eq!(spec.episodes.max(), 30);
    assert_eq!(
        spec.episodes.rule().unwrap().min(),
        10,
        "min defaults to 10"
    );
    assert_eq!(spec.episodes.rule().unwrap().alpha(), 0.05);
}

#[test]
fn missing_required_fields_are_named() {
    for key in ["name", "suites", "episodes", "faults", "backbones"] {
        let found = issues(&with(key, ""));
        assert!(
            found
                .iter()
                .any(|(_, r)| r.contains(&format!("missing field `{key}`"))),
            "{key}: {found:?}"
        );
    }
}

#[test]
fn a_grid_of_only_skipped_cells_is_rejected() {
    let toml = with("calibrators", "[\"cik\"]").replace(
        "faults = [{ kind = \"none\" }, { kind = \"lock\" }, { kind = \"range\", ratio = [0.05] }, { kind = \"friction\", scale = [150] }]",
        "faults = [{ kind = \"friction\", scale = [150] }]",
    );
    let found = issues(&toml);
    assert!(
        found
            .iter()
            .any(|(f, r)| f == "calibrators" && r.contains("every cell would be skipped")),
        "{found:?}"
    );
}

#[test]
fn all_issues_are_reported_at_once() {
    let toml = with("episodes", "0").replace("joints = [0, 1]", "joints = [9]");
    let e = SweepSpec::from_toml_str(&toml).unwrap_err();
    let SpecError::Invalid(list) = &e else {
        panic!("{e}")
    };
    assert_eq!(list.len(), 2, "{list:?}");
    assert!(
        e.to_string().contains("episodes: must be at least 1"),
        "{e}"
    );
}

#[test]
fn json_errors_name_the_path() {
    let e = SweepSpec::from_json_str(r#"{"name":"x","suites":["libero_goal"],"episodes":1,"faults":[{"kind":"range","ratio":"big"}],"backbones":["b"]}"#)
        .unwrap_err();
    let issue = &e.issues()[0];
    // Internally tagged enums are buffered by serde, so the path ends at the entry.
    assert_eq!(issue.field, "faults[0]");
    assert!(
        issue.reason.contains("a number or a list of numbers"),
        "{issue}"
    );
    let e = SweepSpec::from_json_str("{").unwrap_err();
    assert!(e.to_string().contains("not valid JSON"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn parsers_never_panic_on_arbitrary_text(text in "\\PC{0,200}") {
        let _ = SweepSpec::from_toml_str(&text);
        let _ = SweepSpec::from_json_str(&text);
    }

    #[test]
    fn parsers_never_panic_on_mutated_specs(pos in 0usize..400, junk in "[\\[\\]{}=\",.0-9a-z -]{0,12}") {
        let mut text = BASE.to_owned();
        let at = pos.min(text.len());
        if text.is_char_boundary(at) {
            text.insert_str(at, &junk);
        }
        let _ = SweepSpec::from_toml_str(&text);
        let json = serde_json::to_string(&SweepSpec::from_toml_str(BASE).unwrap()).unwrap();
        let at = pos.min(json.len());
        let mut json = json;
        json.insert_str(at, &junk);
        if let Ok(spec) = SweepSpec::from_json_str(&json) {
            // Whatever parses also validates, and survives a round trip.
            let again = SweepSpec::from_json_str(&serde_json::to_string(&spec).unwrap()).unwrap();
            prop_assert_eq!(again, spec);
        }
    }
}

/// The issues come in a fixed order (by field, then by position within it), which tools and
/// users compare; a spec that breaks a rule of every field family pins it.
#[test]
fn issues_come_in_field_order() {
    let toml = r#"
name = ""
suites = ["libero_spatial", "libero_spatial"]
tasks = [0, 0, 99]
episodes = 0
joints = [9, 1, 1]
faults = [{ kind = "range", ratio = [2.0], release_at = [0] }, { kind = "range", ratio = [0.5], release_at = [5] }]
backbones = ["scripted", "scripted"]
calibrators = ["none", "none"]
shard_size = 0
calibrator_checkpoint = { jparc = "" }
"#;
    let fields: Vec<String> = issues(toml).into_iter().map(|(f, _)| f).collect();
    assert_eq!(
        fields,
        [
            "name",
            "suites[1]",
            "tasks[1]",
            // Out of range for each listed suite (the duplicate suite too), as before the split.
            "tasks[2]",
            "tasks[2]",
            "episodes",
            "faults[0].release_at[0]",
            "faults[0].ratio[0]",
            "faults[1]",
            "joints[0]",
            "joints[2]",
            "backbones[1]",
            "calibrators[1]",
            "shard_size",
            "calibrator_checkpoint.jparc",
            "calibrator_checkpoint.jparc",
        ]
    );
}
