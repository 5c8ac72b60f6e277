// eq. (4) of seed 000, one workgroup per particle (the steps in likelihood_terms.wgsl, composed in
// front), its four sums reduced by a shared-memory tree. CPU twin:
// tracking::gpu_likelihood::gpu_twin_likelihood. likelihood_subgroup.wgsl is the same kernel
// reduced with subgroup operations, for adapters that have them.

var<workgroup> red: array<vec4<f32>, WG>;

@compute @workgroup_size(WG)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let p = wid.x + wid.y * nwg.x;
    if (p >= params.n_particles) {
        return;
    }
    red[lid] = particle_terms(p, lid);
    workgroupBarrier();
    for (var st = WG / 2u; st > 0u; st = st >> 1u) {
        if (lid < st) {
            red[lid] = red[lid] + red[lid + st];
        }
        workgroupBarrier();
    }
    if (lid == 0u) {
        out[p] = likelihood_from_sums(red[0]);
    }
}
