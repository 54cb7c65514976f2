fn main() {
    eprintln!("mqnav-sitl: being built");
    std::process::exit(2);
}
