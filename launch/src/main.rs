//! `standoff`: see `standoff --help`, README.md and docs/.

fn main() {
    let code = match standoff::roles::main() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("standoff: {e:#}");
            standoff::cli::code::FAILURE
        }
    };
    std::process::exit(code);
}
