//! Prints the records of an MCAP file (debugging aid).
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::io::Read;

fn main() {
    let path = std::env::args().nth(1).expect("usage: inspect FILE.mcap");
    let mut file = std::fs::File::open(&path).unwrap();
    let mut reader =
        LinearReader::new_with_options(LinearReaderOptions::default().with_emit_chunks(true));
    let mut offset = 0u64;
    while let Some(event) = reader.next_event() {
        match event.unwrap() {
            LinearReadEvent::ReadRequest(n) => {
                let got = file.read(reader.insert(n)).unwrap();
                reader.notify_read(got);
                offset += got as u64;
            }
            LinearReadEvent::Record { opcode, data } => {
                let rec = mcap::parse_record(opcode, data).unwrap();
                let s = format!("{rec:?}");
                println!(
                    "(read {offset}) op {opcode:#04x} len {}: {}",
                    data.len(),
                    &s[..s.len().min(160)]
                );
            }
        }
    }
}
