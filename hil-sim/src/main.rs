//! `hil-sim`: the simulated devices behind real pseudo-terminals (being written).

fn main() {
    eprintln!("hil-sim: not yet implemented in this build");
    std::process::exit(2);
}
