//! The fixed-point avoidance + P-control path as one C-callable function, for the
//! soft-float reachability check. Inputs are integers (mm, mrad); so are outputs.
#![no_std]

use firmware::avoid::{AvoidConfig, AvoidInput, Avoider};
use firmware::control::{Gains, Limits, Point, Pose};
use firmware::math::{Fx, Real};
use firmware::model::P3DX_SH;

/// `input`: x, y mm; heading mrad; goal x, y mm; speed mm/s; driven mm; 16 sonar ranges
/// mm (negative = stale). `out`: v mm/s, ω mrad/s.
#[unsafe(no_mangle)]
pub extern "C" fn fixed_tick(input: &[i32; 23], out: &mut [i32; 2]) {
    let lim = Limits::paper();
    let gains = Gains::paper();
    let mut a = Avoider::new(&P3DX_SH, AvoidConfig::paper(1), gains, lim);
    let mut range_m = [None; 16];
    for (r, &mm) in range_m.iter_mut().zip(&input[7..]) {
        *r = (mm >= 0).then(|| Fx::from_milli(mm));
    }
    let o = a.step(&AvoidInput {
        pose: Pose {
            x_m: Fx::from_milli(input[0]),
            y_m: Fx::from_milli(input[1]),
            th_rad: Fx::from_milli(input[2]),
        },
        goal: Point {
            x_m: Fx::from_milli(input[3]),
            y_m: Fx::from_milli(input[4]),
        },
        vel_m_s: Fx::from_milli(input[5]),
        range_m,
        driven_m: Fx::from_milli(input[6]),
    });
    out[0] = o.cmd.vel_m_s.to_milli();
    out[1] = o.cmd.rot_vel_rad_s.to_milli();
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}
