//! Put memory.x where the linker finds it, add the link arguments to the binary (so a
//! RUSTFLAGS override cannot drop them), and take the fleet key from the file that
//! `PIONEER_FLEET_KEY_FILE` names: no key lives in the source, and a build without one
//! fails here, saying how to make one.
use std::{env, fs, path::PathBuf, process::exit};

const KEY_VAR: &str = "PIONEER_FLEET_KEY_FILE";

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").unwrap());
    fs::copy("memory.x", out.join("memory.x")).unwrap();
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");
    if env::var("TARGET").is_ok_and(|t| t.starts_with("thumb")) {
        println!("cargo:rustc-link-arg-bins=--nmagic");
        println!("cargo:rustc-link-arg-bins=-Tlink.x");
    }

    println!("cargo:rerun-if-env-changed={KEY_VAR}");
    let Some(path) = env::var_os(KEY_VAR) else {
        eprintln!(
            "error: no fleet key. Set {KEY_VAR} to a file holding your fleet's 32-byte key \
             (kept outside git), e.g.\n  head -c 32 /dev/urandom > $HOME/fleet.key\n  \
             {KEY_VAR}=$HOME/fleet.key cargo build --release\nEvery robot and `host-sim drive \
             --key-file` must use the same file."
        );
        exit(1);
    };
    let path = PathBuf::from(path);
    println!("cargo:rerun-if-changed={}", path.display());
    let contents = fs::read(&path).unwrap_or_else(|e| {
        eprintln!("error: {KEY_VAR}={}: {e}", path.display());
        exit(1);
    });
    let key = protocol::Key::from_file(&contents).unwrap_or_else(|e| {
        eprintln!("error: {KEY_VAR}={}: {e}", path.display());
        exit(1);
    });
    fs::write(
        out.join("fleet_key.rs"),
        format!(
            "/// The fleet key, from {KEY_VAR} at build time.\nconst FLEET_KEY: [u8; 32] = {:?};\n",
            key.0
        ),
    )
    .unwrap();
}
