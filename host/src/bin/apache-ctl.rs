//! `apache-ctl`: the mission planner's client of the head daemon (being written).

fn main() {
    eprintln!("apache-ctl: not yet implemented in this build");
    std::process::exit(2);
}
