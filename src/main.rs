//! The `gbar` command: flag parsing and wiring only; the work is in the library.

mod cli;

fn main() {
    std::process::exit(cli::main());
}
