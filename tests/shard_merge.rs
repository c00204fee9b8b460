//! `--shard K/N` and `vsgrasp merge`: the parts of a run, merged, are byte for byte the report
//! of the whole run (`table1.json` of Experiment 2, `sweep.json` of a sweep), and an incomplete
//! set of parts is refused.

use std::path::{Path, PathBuf};
use std::process::Command;

fn vsgrasp(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_vsgrasp"))
        .args(args)
        .output()
        .unwrap();
    out
}

fn ok(args: &[String]) {
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = vsgrasp(&args);
    assert!(
        out.status.success(),
        "vsgrasp {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vsgrasp-shard-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

/// Run `command` whole and in three parts, merge the parts, compare `file` byte for byte. The
/// commands below hold two (object, seed) pairs, so the third part is empty, as an array job
/// with more tasks than pairs leaves it, and still merges.
fn merged_equals_whole(command: &[&str], file: &str) {
    let dir = scratch(command[0]);
    let base: Vec<String> = command.iter().map(|a| a.to_string()).collect();
    let whole = dir.join("whole");
    ok(&[base.clone(), vec!["--out".into(), s(&whole)]].concat());
    let parts: Vec<PathBuf> = (0..3).map(|k| dir.join(format!("part{k}"))).collect();
    for (k, p) in parts.iter().enumerate() {
        ok(&[
            base.clone(),
            vec!["--out".into(), s(p), "--shard".into(), format!("{k}/3")],
        ]
        .concat());
    }
    // The trials each part holds (every row's count added up): the third part has none.
    let held: Vec<u64> = parts
        .iter()
        .map(|p| {
            let v: serde_json::Value =
                serde_json::from_slice(&std::fs::read(p.join(file)).unwrap()).unwrap();
            v["rows"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| r["trials"].as_u64().unwrap())
                .sum()
        })
        .collect();
    assert!(
        held[0] > 0 && held[1] > 0 && held[2] == 0,
        "trials per part {held:?}"
    );
    let merged = dir.join("merged");
    let mut merge = vec!["merge".to_string(), "--out".into(), s(&merged)];
    merge.extend(parts.iter().map(|p| s(p)));
    ok(&merge);
    let (a, b) = (
        std::fs::read(whole.join(file)).unwrap(),
        std::fs::read(merged.join(file)).unwrap(),
    );
    assert!(a == b, "merged {file} differs from the whole run's");
    // The whole run's report alone is rewritten as it is (figures re-rendered), and a whole
    // report among parts is refused.
    let again = dir.join("again");
    ok(&["merge".into(), "--out".into(), s(&again), s(&whole)]);
    assert!(std::fs::read(again.join(file)).unwrap() == a);
    let out = vsgrasp(&[
        "merge",
        "--out",
        &s(&dir.join("mixed")),
        &s(&whole),
        &s(&parts[1]),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("whole run's report"));
    // Two of the three parts: refused, naming the missing one.
    let out = vsgrasp(&[
        "merge",
        "--out",
        &s(&dir.join("bad")),
        &s(&parts[0]),
        &s(&parts[2]),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("parts missing: 1/3"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn experiment2_parts_merge_into_the_whole_table() {
    merged_equals_whole(
        &[
            "experiment2",
            "--synthesizer",
            "antipodal",
            "--objects",
            "random:42,tea_box",
            "--trials-per-object",
            "1",
            "--controllers",
            "pbvs-open-loop",
            "--static-controllers",
            "pbvs-open-loop",
        ],
        "table1.json",
    );
}

#[test]
fn sweep_parts_merge_into_the_whole_sweep() {
    merged_equals_whole(
        &[
            "sweep",
            "--synthesizer",
            "antipodal",
            "--objects",
            "random:42,tea_box",
            "--trials-per-object",
            "1",
            "--speeds",
            "0,0.05",
            "--controllers",
            "pbvs-open-loop",
        ],
        "sweep.json",
    );
}
