// Gradient scatter without float atomics: a compare-exchange loop on the
// f32's bits. Same binding as scatter_atomic.wgsl.
@group(1) @binding(0) var<storage, read_write> grad: array<atomic<u32>>;

fn scatter_add(i: u32, v: f32) {
    if v == 0.0 { return; }
    var old = atomicLoad(&grad[i]);
    loop {
        let r = atomicCompareExchangeWeak(&grad[i], old, bitcast<u32>(bitcast<f32>(old) + v));
        if r.exchanged { break; }
        old = r.old_value;
    }
}
