// SuperGlue's optimal-transport layer: score matrix with dustbins, log-space Sinkhorn
// iterations, log assignment. CPU twin: backend::cpu::optimal_transport.
//
// Per image of the batch, Z is (m+1)×(n+1) row-major in `z` (the op's output buffer); u
// ((m+1) per image) and v ((n+1) per image) are the dual potentials.
//   couplings: Z = [[a·b/√D, bin], [bin, bin]], u = v = 0    (one thread per element)
//   rows:      u_i = log μ_i − logsumexp_j(Z_ij + v_j)       (one workgroup per row)
//   cols:      v_j = log ν_j − logsumexp_i(Z_ij + u_i)       (one workgroup per TX columns)
//   finish:    Z_ij += u_i + v_j − log_norm                  (one thread per element)
// logsumexp is accumulated online as (max, Σ exp(x − max)) pairs, merged in workgroup memory.

struct SinkhornParams {
    m: u32,         // tokens of a (rows without the dustbin)
    n: u32,         // tokens of b (columns without the dustbin)
    d: u32,         // descriptor channels
    total: u32,     // batch · (m+1) · (n+1)
    scale: f32,     // 1 / √D
    bin: f32,       // dustbin score
    log_norm: f32,  // −log(m + n)
    log_m: f32,     // log m
    log_n: f32,     // log n
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<uniform> p: SinkhornParams;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> z: array<f32>;
@group(0) @binding(4) var<storage, read_write> u: array<f32>;
@group(0) @binding(5) var<storage, read_write> v: array<f32>;

const WG: u32 = 64u;
const TX: u32 = 16u;
const TY: u32 = 16u;
// A finite stand-in for −∞ (exp of it minus any finite score is 0).
const LOW: f32 = -3.0e38;

@compute @workgroup_size(WG)
fn couplings(@builtin(global_invocation_id) gid: vec3<u32>,
             @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = gid.x + gid.y * nwg.x * WG;
    if k >= p.total { return; }
    let rows = p.m + 1u;
    let cols = p.n + 1u;
    let img = k / (rows * cols);
    let e = k % (rows * cols);
    let i = e / cols;
    let j = e % cols;
    var s = p.bin;
    if i < p.m && j < p.n {
        let ab = img * p.d * p.m;
        let bb = img * p.d * p.n;
        var acc = 0.0;
        for (var c = 0u; c < p.d; c++) {
            acc += a[ab + c * p.m + i] * b[bb + c * p.n + j];
        }
        s = acc * p.scale;
    }
    z[k] = s;
    if i == 0u {
        v[img * cols + j] = 0.0;
    }
    if j == 0u {
        u[img * rows + i] = 0.0;
    }
}

// Merge of two online logsumexp states (max, sum).
fn merge(x: vec2<f32>, y: vec2<f32>) -> vec2<f32> {
    let mx = max(x.x, y.x);
    return vec2<f32>(mx, x.y * exp(x.x - mx) + y.y * exp(y.x - mx));
}

fn push(st: vec2<f32>, x: f32) -> vec2<f32> {
    if x > st.x {
        return vec2<f32>(x, st.y * exp(st.x - x) + 1.0);
    }
    return vec2<f32>(st.x, st.y + exp(x - st.x));
}

var<workgroup> row_acc: array<vec2<f32>, WG>;

// grid (m+1, batch): workgroup (row, image).
@compute @workgroup_size(WG)
fn rows(@builtin(workgroup_id) wid: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let cols = p.n + 1u;
    let i = wid.x;
    let img = wid.y;
    let zb = (img * (p.m + 1u) + i) * cols;
    let vb = img * cols;
    var st = vec2<f32>(LOW, 0.0);
    for (var j = lid; j < cols; j += WG) {
        st = push(st, z[zb + j] + v[vb + j]);
    }
    row_acc[lid] = st;
    workgroupBarrier();
    for (var h2 = WG / 2u; h2 > 0u; h2 /= 2u) {
        if lid < h2 {
            row_acc[lid] = merge(row_acc[lid], row_acc[lid + h2]);
        }
        workgroupBarrier();
    }
    if lid == 0u {
        var log_mu = p.log_norm;
        if i == p.m {
            log_mu = p.log_n + p.log_norm;
        }
        let r = row_acc[0];
        u[img * (p.m + 1u) + i] = log_mu - (r.x + log(r.y));
    }
}

var<workgroup> col_acc: array<vec2<f32>, TX * TY>;

// grid (⌈(n+1)/TX⌉, batch): lane x is a column of the tile, lane y strides over the rows.
@compute @workgroup_size(TX, TY)
fn cols(@builtin(workgroup_id) wid: vec3<u32>,
        @builtin(local_invocation_id) lid: vec3<u32>) {
    let rows = p.m + 1u;
    let cols = p.n + 1u;
    let j = wid.x * TX + lid.x;
    let img = wid.y;
    let zb = img * rows * cols;
    let ub = img * rows;
    var st = vec2<f32>(LOW, 0.0);
    if j < cols {
        for (var i = lid.y; i < rows; i += TY) {
            st = push(st, z[zb + i * cols + j] + u[ub + i]);
        }
    }
    let slot = lid.y * TX + lid.x;
    col_acc[slot] = st;
    workgroupBarrier();
    for (var h2 = TY / 2u; h2 > 0u; h2 /= 2u) {
        if lid.y < h2 {
            col_acc[slot] = merge(col_acc[slot], col_acc[slot + h2 * TX]);
        }
        workgroupBarrier();
    }
    if lid.y == 0u && j < cols {
        var log_nu = p.log_norm;
        if j == p.n {
            log_nu = p.log_m + p.log_norm;
        }
        let r = col_acc[lid.x];
        v[img * cols + j] = log_nu - (r.x + log(r.y));
    }
}

@compute @workgroup_size(WG)
fn finish(@builtin(global_invocation_id) gid: vec3<u32>,
          @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = gid.x + gid.y * nwg.x * WG;
    if k >= p.total { return; }
    let rows = p.m + 1u;
    let cols = p.n + 1u;
    let img = k / (rows * cols);
    let e = k % (rows * cols);
    let i = e / cols;
    let j = e % cols;
    z[k] = z[k] + u[img * rows + i] + v[img * cols + j] - p.log_norm;
}
