//! The stable-Rust driver of a target, for when no fuzzer is at hand:
//!
//! - `TARGET FILE|DIR...` runs every file once (folders recursively): a crash reproducer
//!   and a corpus check;
//! - `TARGET` with no argument runs standard input once (AFL++ `-Q`/`-n`, honggfuzz);
//!   in both a panic aborts the process, so a fuzzer sees a crash;
//! - `TARGET --mutate N [--seed S] FILE|DIR...` runs N random mutations of those files
//!   (byte flips, inserted, deleted and duplicated spans, truncation, numbers and
//!   tokens swapped in, splices of two files) and writes the first input that panics to
//!   `artifacts/TARGET/crash-SEED-CASE`, exiting 1.
//! - `TARGET --write-seeds DIR` writes small valid inputs ([`crate::seeds`]) into DIR,
//!   to start a corpus.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Runs the driver for `target` on the process's arguments; the exit status.
pub fn main(target: &str, f: fn(&[u8])) -> i32 {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(target, f, &args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("{target}: {e}");
            2
        }
    }
}

fn run(target: &str, f: fn(&[u8]), args: &[String]) -> Result<i32, String> {
    let mut mutate: Option<u64> = None;
    let mut seed: u64 = 1;
    let mut paths = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut number = |what: &str| {
            it.next()
                .and_then(|v| v.replace('_', "").parse::<u64>().ok())
                .ok_or_else(|| format!("{what} needs a whole number"))
        };
        match a.as_str() {
            "--mutate" => mutate = Some(number("--mutate")?),
            "--seed" => seed = number("--seed")?,
            "--write-seeds" => {
                let dir = it.next().ok_or("--write-seeds needs a folder")?;
                return write_seeds(target, Path::new(dir)).map(|()| 0);
            }
            "-h" | "--help" => {
                println!(
                    "{target} [--mutate N [--seed S]] [FILE|DIR...]  (no path: stdin)\n{target} --write-seeds DIR"
                );
                return Ok(0);
            }
            p => paths.push(PathBuf::from(p)),
        }
    }
    let mut files = Vec::new();
    for p in &paths {
        collect(p, &mut files)?;
    }
    match mutate {
        None => {
            // A panic is a crash to whatever runs us.
            let hook = std::panic::take_hook();
            std::panic::set_hook(Box::new(move |info| {
                hook(info);
                std::process::abort();
            }));
            if paths.is_empty() {
                let mut data = Vec::new();
                std::io::stdin()
                    .read_to_end(&mut data)
                    .map_err(|e| format!("stdin: {e}"))?;
                f(&data);
            }
            for file in &files {
                let data = std::fs::read(file).map_err(|e| format!("{}: {e}", file.display()))?;
                f(&data);
            }
            eprintln!("{target}: {} inputs, no crash", files.len().max(1));
            Ok(0)
        }
        Some(cases) => {
            let seeds: Vec<Vec<u8>> = files
                .iter()
                .map(|p| std::fs::read(p).map_err(|e| format!("{}: {e}", p.display())))
                .collect::<Result<_, _>>()?;
            if seeds.is_empty() {
                return Err("--mutate needs seed files".into());
            }
            Ok(mutate_run(target, f, &seeds, cases, seed))
        }
    }
}

fn write_seeds(target: &str, dir: &Path) -> Result<(), String> {
    let seeds = crate::seeds(target);
    if seeds.is_empty() {
        return Err(format!(
            "no built-in seeds for `{target}`: use graphs/, tests/graphs/ and tests/bad/graphs/"
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    for (name, bytes) in seeds {
        let path = dir.join(name);
        std::fs::write(&path, bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(())
}

/// Files under `p` (itself when a file), in name order.
fn collect(p: &Path, out: &mut Vec<PathBuf>) -> Result<(), String> {
    if p.is_dir() {
        let mut entries: Vec<PathBuf> = std::fs::read_dir(p)
            .map_err(|e| format!("{}: {e}", p.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .collect();
        entries.sort();
        for e in entries {
            collect(&e, out)?;
        }
        Ok(())
    } else if p.is_file() {
        out.push(p.to_path_buf());
        Ok(())
    } else {
        Err(format!("{}: no such file or folder", p.display()))
    }
}

/// xorshift64*: small, seeded, good enough to pick mutations.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
}

/// Numbers that make headers lie: zero, one, limits, huge counts.
const NUMBERS: &[&str] = &[
    "0",
    "1",
    "3",
    "-1",
    "255",
    "65536",
    "4294967295",
    "18446744073709551615",
    "4000000000000",
    "1e30",
    "nan",
    "inf",
];

/// Tokens of the formats: PCD and PLY keywords, YAML and RON punctuation, graph keys.
const TOKENS: &[&str] = &[
    "\n",
    " ",
    ":",
    "- ",
    "{",
    "}",
    "[",
    "]",
    "(",
    ")",
    ",",
    "\"",
    "'",
    "#",
    "&a",
    "*a",
    "!!str",
    "~",
    "null",
    "---",
    "FIELDS ",
    "SIZE ",
    "TYPE ",
    "COUNT ",
    "WIDTH ",
    "HEIGHT ",
    "POINTS ",
    "DATA ascii",
    "DATA binary",
    "DATA binary_compressed",
    "VIEWPOINT ",
    "element vertex ",
    "property float ",
    "property list uchar int ",
    "format ascii 1.0",
    "end_header\n",
    "in: ",
    "plugin: ",
    "params: ",
    "id: ",
    "on_error: ",
    ".rest",
    "source",
    "test.pass",
];

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut b = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(4) {
        let n = b.len();
        let at = rng.below(n + 1);
        match rng.below(9) {
            0 if n > 0 => {
                let i = rng.below(n);
                b[i] ^= 1 + rng.below(255) as u8;
            }
            1 => b.insert(at, rng.next() as u8),
            2 if n > 0 => {
                let end = (at + 1 + rng.below(40)).min(n);
                b.drain(at.min(end)..end);
            }
            3 => b.truncate(at),
            4 => {
                let end = (at + 1 + rng.below(64)).min(n);
                let piece = b[at.min(end)..end].to_vec();
                b.splice(end..end, piece);
            }
            5 => {
                // Replace a run of digits near the start (a header number).
                let head = n.min(600);
                let starts: Vec<usize> = (0..head)
                    .filter(|&i| b[i].is_ascii_digit() && (i == 0 || !b[i - 1].is_ascii_digit()))
                    .collect();
                if !starts.is_empty() {
                    let s = starts[rng.below(starts.len())];
                    let e = (s..n).find(|&i| !b[i].is_ascii_digit()).unwrap_or(n);
                    let num = NUMBERS[rng.below(NUMBERS.len())].as_bytes().to_vec();
                    b.splice(s..e, num);
                }
            }
            6 if n >= 4 => {
                let i = rng.below(n - 3);
                b[i..i + 4].copy_from_slice(&(rng.next() as u32).to_le_bytes());
            }
            7 => {
                let t = TOKENS[rng.below(TOKENS.len())].as_bytes().to_vec();
                b.splice(at..at, t);
            }
            _ => {
                // Splice: this file's head, another's tail.
                let other = &seeds[rng.below(seeds.len())];
                let from = rng.below(other.len() + 1);
                b.truncate(at);
                b.extend_from_slice(&other[from..]);
            }
        }
    }
    b
}

fn mutate_run(target: &str, f: fn(&[u8]), seeds: &[Vec<u8>], cases: u64, seed: u64) -> i32 {
    let mut rng = Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1);
    let start = Instant::now();
    for case in 0..cases {
        let input = mutate(&mut rng, seeds);
        if std::panic::catch_unwind(|| f(&input)).is_err() {
            let dir = Path::new("artifacts").join(target);
            let path = dir.join(format!("crash-{seed}-{case}"));
            let saved = std::fs::create_dir_all(&dir).and_then(|()| std::fs::write(&path, &input));
            match saved {
                Ok(()) => eprintln!(
                    "{target}: case {case} panicked; input in {} (rerun: {target} {})",
                    path.display(),
                    path.display()
                ),
                Err(e) => eprintln!("{target}: case {case} panicked; could not save it: {e}"),
            }
            return 1;
        }
        if (case + 1) % 100_000 == 0 {
            eprintln!(
                "{target}: {} cases, {:.0} s",
                case + 1,
                start.elapsed().as_secs_f64()
            );
        }
    }
    eprintln!(
        "{target}: {cases} mutations of {} files, no panic ({:.1} s)",
        seeds.len(),
        start.elapsed().as_secs_f64()
    );
    0
}
