//! Cost of signing and checking: a velocity command (about 120 bytes) and a 1501-point lidar
//! frame (about 18 kB encoded). `cargo bench -p auth`.

use auth::{MessageKey, KEY_BYTES};

fn main() {
    divan::main();
}

const KEY_EXPR: &str = "cbf/g1/cmd";

#[divan::bench(args = [120, 18_100])]
fn sign(bencher: divan::Bencher, bytes: usize) {
    let key = MessageKey::from_bytes([7; KEY_BYTES]);
    let payload = vec![0x5au8; bytes];
    bencher.bench(|| key.tag(divan::black_box(KEY_EXPR), divan::black_box(&payload)));
}

#[divan::bench(args = [120, 18_100])]
fn check(bencher: divan::Bencher, bytes: usize) {
    let key = MessageKey::from_bytes([7; KEY_BYTES]);
    let payload = vec![0x5au8; bytes];
    let tag = key.tag(KEY_EXPR, &payload);
    bencher.bench(|| {
        key.check(
            divan::black_box(KEY_EXPR),
            divan::black_box(&payload),
            Some(&tag),
        )
    });
}
