//! One line at the start of a build whose checkout has no test environment: the vision,
//! Franka and Python tests need the venvs `bash tests/setup.sh` makes.
fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for venv in [".venv", ".venv-franka"] {
        let python = root.join(venv).join("bin/python");
        println!("cargo:rerun-if-changed={}", python.display());
        if !python.exists() {
            println!("cargo:warning=no {venv} in this checkout: run `bash tests/setup.sh` first (the vision, Franka and Python tests need it)");
        }
    }
}
