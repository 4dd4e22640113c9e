//! `segbench policies`: the registered policies, one line each (name and description).

use segbench_policies::registry::POLICIES;

/// Prints every registered policy.
pub fn run() {
    for p in POLICIES {
        println!("{:10} {}", p.name, p.about);
    }
}
