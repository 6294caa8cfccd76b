//! Spec parsing never panics: arbitrary strings, and the embedded presets and paper specs
//! with lines deleted, duplicated or given hostile values, go through `presets::parse`
//! (the same `toml::from_str` a submitted spec goes through), `validate` and the cost
//! check, and end in a value or an error. Fixed case counts keep it to a few seconds.

use poms_envs::EnvKind;
use poms_master::config::{Algo, ExperimentSpec};
use poms_master::presets;
use proptest::prelude::*;

/// Values a hostile or careless spec might hold.
const HOSTILE: &[&str] = &[
    "0",
    "-1",
    "18446744073709551615",
    "18446744073709551616",
    "-9223372036854775808",
    "9223372036854775807",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "-inf",
    "0.0",
    "-0.0",
    "1e-320",
    "\"\"",
    "\"x\"",
    "\"striker2d\"",
    "\"poms\"",
    "true",
    "[]",
    "[1, 2, 3]",
    "{}",
    "{ a = 1 }",
    "1979-05-27T07:32:00Z",
    "4294967296",
    "65536",
    "100001",
];

/// Every spec text a user could start from: the presets and the paper spec of every env
/// and algorithm, as `spec.toml` writes them.
fn seeds() -> Vec<String> {
    let mut seeds: Vec<String> = presets::PRESETS
        .iter()
        .map(|(_, t)| (*t).to_owned())
        .collect();
    for env in EnvKind::ALL {
        for algo in [Algo::MapeIso, Algo::Poms, Algo::Dde, Algo::PsGlorot] {
            let spec = ExperimentSpec::paper(*env, algo, 10_000, 1);
            seeds.push(toml::to_string(&spec).expect("a spec serializes"));
        }
    }
    seeds
}

#[derive(Debug, Clone)]
enum Mutation {
    /// Line `line` gets value HOSTILE[value] after its `=`.
    Value {
        line: usize,
        value: usize,
    },
    Delete {
        line: usize,
    },
    Duplicate {
        line: usize,
    },
    /// Bytes of line `line` cut at `at`.
    Truncate {
        line: usize,
        at: usize,
    },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<usize>(), 0..HOSTILE.len()).prop_map(|(line, value)| Mutation::Value { line, value }),
        1 => any::<usize>().prop_map(|line| Mutation::Delete { line }),
        1 => any::<usize>().prop_map(|line| Mutation::Duplicate { line }),
        1 => (any::<usize>(), any::<usize>()).prop_map(|(line, at)| Mutation::Truncate { line, at }),
    ]
}

fn mutate(text: &str, mutations: &[Mutation]) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    for mutation in mutations {
        if lines.is_empty() {
            break;
        }
        let n = lines.len();
        match *mutation {
            Mutation::Value { line, value } => {
                let line = &mut lines[line % n];
                if let Some((key, _)) = line.split_once('=') {
                    *line = format!("{key}= {}", HOSTILE[value]);
                }
            }
            Mutation::Delete { line } => {
                lines.remove(line % n);
            }
            Mutation::Duplicate { line } => {
                let copy = lines[line % n].clone();
                lines.insert(line % n, copy);
            }
            Mutation::Truncate { line, at } => {
                let line = &mut lines[line % n];
                let mut at = at % (line.len() + 1);
                while !line.is_char_boundary(at) {
                    at -= 1;
                }
                line.truncate(at);
            }
        }
    }
    lines.join("\n")
}

/// What a master does with a submitted spec, up to where it would start it.
fn check(text: &str) {
    let Ok(spec) = presets::parse("fuzz", text) else {
        return;
    };
    if spec.validate().is_err() {
        return;
    }
    // A spec that passed serializes again (it becomes `spec.toml`) and costs something.
    let _ = toml::to_string(&spec).expect("a valid spec serializes");
    let _ = spec.check_cost(64 << 20);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_text_never_panics(text in "\\PC{0,400}") {
        check(&text);
    }

    #[test]
    fn arbitrary_key_values_never_panic(
        keys in proptest::collection::vec(("[a-z_.]{1,24}", "\\PC{0,24}"), 0..12)
    ) {
        let text: String = keys.iter().map(|(k, v)| format!("{k} = {v}\n")).collect();
        check(&text);
    }

    #[test]
    fn mutated_valid_specs_never_panic(
        seed in any::<prop::sample::Index>(),
        mutations in proptest::collection::vec(mutation(), 1..6),
    ) {
        let seeds = seeds();
        let text = mutate(&seeds[seed.index(seeds.len())], &mutations);
        check(&text);
    }
}

#[test]
fn the_seeds_are_valid_specs() {
    for text in seeds() {
        let spec = presets::parse("seed", &text).expect("parses");
        spec.validate().expect("valid");
    }
}
