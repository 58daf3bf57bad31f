// Bake the run-time path of libmujoco into every binary and test of this package, so nothing needs
// LD_LIBRARY_PATH (see ../shared/notes/mujoco-rs.md). The directory is the one mujoco-rs links
// against, set in .cargo/config.toml and created by `make setup`.
fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") else {
        println!(
            "cargo::warning=MUJOCO_DYNAMIC_LINK_DIR is unset: run `make setup` (it installs libmujoco for mujoco-rs)"
        );
        return;
    };
    match std::fs::canonicalize(&dir) {
        Ok(dir) => println!("cargo::rustc-link-arg=-Wl,-rpath,{}", dir.display()),
        Err(_) => panic!("libmujoco directory {dir} is missing: run `make setup` first"),
    }
}
