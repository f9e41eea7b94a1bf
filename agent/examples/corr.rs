//! Debug helper: Pearson correlation of two grey images under the 8 flips/rotations.
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let x = image::open(&a[1]).unwrap().to_luma32f();
    let y = image::open(&a[2]).unwrap().to_luma32f();
    let n = x.width() as usize;
    let xs = x.into_raw();
    let ys = y.into_raw();
    for t in 0..8 {
        let m: Vec<f32> = (0..n * n)
            .map(|i| {
                let (r, c) = (i / n, i % n);
                let (r, c) = if t & 4 != 0 { (c, r) } else { (r, c) };
                let r = if t & 1 != 0 { n - 1 - r } else { r };
                let c = if t & 2 != 0 { n - 1 - c } else { c };
                ys[r * n + c]
            })
            .collect();
        println!("{t}: {:.4}", agent::integrate::pearson(&xs, &m, |i| xs[i] > 0.0));
    }
}
