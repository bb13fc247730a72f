//! Real spherical harmonics of a unit direction, degrees 1..=4 (1, 4, 9 or
//! 16 coefficients), with tiny-cuda-nn's constants and sign convention.

/// Number of coefficients of degree `deg` (1..=4).
pub const fn sh_coeffs(deg: usize) -> usize {
    deg * deg
}

/// Writes the `deg * deg` SH coefficients of unit direction `d` into `out`.
#[inline]
pub fn sh_encode(deg: usize, d: [f32; 3], out: &mut [f32]) {
    let [x, y, z] = d;
    let (xy, xz, yz, x2, y2, z2) = (x * y, x * z, y * z, x * x, y * y, z * z);
    out[0] = 0.282_094_79;
    if deg <= 1 {
        return;
    }
    out[1] = -0.488_602_51 * y;
    out[2] = 0.488_602_51 * z;
    out[3] = -0.488_602_51 * x;
    if deg <= 2 {
        return;
    }
    out[4] = 1.092_548_4 * xy;
    out[5] = -1.092_548_4 * yz;
    out[6] = 0.946_174_7 * z2 - 0.315_391_57;
    out[7] = -1.092_548_4 * xz;
    out[8] = 0.546_274_2 * x2 - 0.546_274_2 * y2;
    if deg <= 3 {
        return;
    }
    out[9] = 0.590_043_6 * y * (-3.0 * x2 + y2);
    out[10] = 2.890_611_4 * xy * z;
    out[11] = 0.457_045_8 * y * (1.0 - 5.0 * z2);
    out[12] = 0.373_176_33 * z * (5.0 * z2 - 3.0);
    out[13] = 0.457_045_8 * x * (1.0 - 5.0 * z2);
    out[14] = 1.445_305_7 * z * (x2 - y2);
    out[15] = 0.590_043_6 * x * (-x2 + 3.0 * y2);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    #[test]
    fn known_values() {
        let mut o = [0f32; 16];
        sh_encode(4, [0.0, 0.0, 1.0], &mut o);
        // Along +z only the m = 0 harmonics are non-zero: Y_l0(0) = sqrt((2l+1)/4pi).
        let y_l0 = |l: f32| ((2.0 * l + 1.0) / (4.0 * std::f32::consts::PI)).sqrt();
        assert!((o[0] - y_l0(0.0)).abs() < 1e-6);
        assert!((o[2] - y_l0(1.0)).abs() < 1e-6);
        assert!((o[6] - y_l0(2.0)).abs() < 1e-5);
        assert!((o[12] - y_l0(3.0)).abs() < 1e-5);
        for i in [1, 3, 4, 5, 7, 8, 9, 10, 11, 13, 14, 15] {
            assert_eq!(o[i], 0.0, "coefficient {i}");
        }
    }

    #[test]
    fn orthonormal_on_the_sphere() {
        // Monte Carlo: E[Y_i Y_j] * 4pi = delta_ij.
        let mut rng = Pcg32::new(5, 0);
        let n = 200_000;
        let mut acc = vec![0f64; 256];
        let mut o = [0f32; 16];
        for _ in 0..n {
            let (a, b, c) = (rng.normal(), rng.normal(), rng.normal());
            let r = (a * a + b * b + c * c).sqrt();
            sh_encode(4, [a / r, b / r, c / r], &mut o);
            for i in 0..16 {
                for j in 0..16 {
                    acc[i * 16 + j] += (o[i] * o[j]) as f64;
                }
            }
        }
        for i in 0..16 {
            for j in 0..16 {
                let v = acc[i * 16 + j] / n as f64 * 4.0 * std::f64::consts::PI;
                let e = if i == j { 1.0 } else { 0.0 };
                assert!((v - e).abs() < 0.05, "<Y{i},Y{j}> = {v}");
            }
        }
    }
}
