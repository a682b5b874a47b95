use host_sim::scenario::Scenario;
use host_sim::sim::Sim;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut sim = Sim::new(Scenario::load(&args[1]).unwrap(), 1).unwrap();
    let t: u64 = args[2].parse().unwrap();
    let id: usize = args[3].parse().unwrap();
    while sim.now_ms < t {
        sim.step();
    }
    println!("{:?}", sim.robots[id].pose);
    println!("{}", sim.robots[id].brain.debug());
}
