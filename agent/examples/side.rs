//! Debug helper: writes two grey images side by side.
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let x = image::open(&a[1]).unwrap().to_luma8();
    let y = image::open(&a[2]).unwrap().to_luma8();
    let mut out = image::GrayImage::new(x.width() + y.width(), x.height().max(y.height()));
    image::imageops::overlay(&mut out, &x, 0, 0);
    image::imageops::overlay(&mut out, &y, i64::from(x.width()), 0);
    out.save(&a[3]).unwrap();
}
