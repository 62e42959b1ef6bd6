//! The yardstick for the FVRS tables: the expected discounted return of the best policy that
//! sees every rock's type (FVRS full; an upper bound for the noise variants too), at the
//! thesis' horizons, discount 0.95 and reward scale 0.1, next to the thesis' COPS-CG values.
//!
//! ```sh
//! cargo run --release --example fvrs_optimum
//! ```

use cops::actor::rocks::{EdgeRule, Layout, RockGrid};

fn main() {
    // (n, k, horizon, thesis Table 3.1 COPS-CG full, noise)
    let instances = [
        (5, 5, 25, 2.14, 1.94),
        (5, 7, 35, 2.66, 2.45),
        (7, 8, 50, 1.66, 1.32),
    ];
    println!("| instance | optimum (full information) | thesis COPS-CG full | noise |");
    println!("|---|---|---|---|");
    for (n, k, horizon, full, noise) in instances {
        let layout = Layout::standard(n, k).expect("a standard layout");
        // The sensor plays no part when every type is seen.
        let grid = RockGrid::new(layout, EdgeRule::Terminate, 1.0);
        let optimum = 0.1 * grid.full_information_optimum(0.95, horizon);
        println!("| FVRS({n},{k}), horizon {horizon} | {optimum:.3} | {full:.2} | {noise:.2} |");
    }
}
