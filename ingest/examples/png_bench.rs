use std::time::Instant;
fn main() {
    let mut seed = 1u32;
    let imgs: Vec<Vec<u8>> = (0..500).map(|k| {
        let img = image::RgbImage::from_fn(64, 64, |x, y| {
            seed ^= seed << 13; seed ^= seed >> 17; seed ^= seed << 5;
            let b = 90.0 + y as f32 * 1.5 + (seed & 3) as f32 + k as f32 * 0.01;
            image::Rgb([b as u8, (b * 0.9) as u8, (b * 0.8 + x as f32 * 0.3) as u8])
        });
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    }).collect();
    let mut buf = vec![];
    let t = Instant::now();
    for _ in 0..20 { for b in &imgs {
        let mut r = png::Decoder::new(std::io::Cursor::new(b.as_slice())).read_info().unwrap();
        buf.resize(r.output_buffer_size().unwrap(), 0);
        r.next_frame(&mut buf).unwrap();
        r.finish().unwrap();
    }}
    let dt = t.elapsed().as_secs_f64();
    println!("png decode: {:.1} us/frame", dt / 10000.0 * 1e6);
    let all: Vec<u8> = imgs.concat();
    let t = Instant::now();
    for _ in 0..20 { blake3::hash(&all); }
    println!("blake3: {:.2} GB/s", (all.len() * 20) as f64 / t.elapsed().as_secs_f64() / 1e9);
}
