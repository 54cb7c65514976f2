fn main() {
    eprintln!("mqnav-sitl: the replay harness is not built yet (see the SITL issue)");
    std::process::exit(2);
}
