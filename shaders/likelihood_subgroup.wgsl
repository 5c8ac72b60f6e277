// eq. (4) of seed 000, one workgroup per particle (the steps in likelihood_terms.wgsl, composed in
// front), its four sums reduced with subgroup operations: each subgroup adds its threads' sums
// in registers (subgroupAdd), its first thread parks the result, and one barrier later thread 0
// adds the subgroups' results. One barrier instead of the tree's log2(WG) + 1. Needs a device
// opened with wgpu's SUBGROUP feature (naga takes subgroup operations without an `enable`
// directive; the `_subgroup` file suffix is what tests/shader_validation.rs validates them by);
// likelihood.wgsl is the portable twin. CPU twin: tracking::gpu_likelihood::gpu_twin_likelihood.

/// One slot per subgroup (a subgroup has at least one thread, so WG slots always suffice).
var<workgroup> red: array<vec4<f32>, WG>;

@compute @workgroup_size(WG)
fn main(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(subgroup_id) subgroup: u32,
    @builtin(num_subgroups) subgroups: u32,
) {
    let p = wid.x + wid.y * nwg.x;
    if (p >= params.n_particles) {
        return;
    }
    let sums = subgroupAdd(particle_terms(p, lid));
    if (lane == 0u) {
        red[subgroup] = sums;
    }
    workgroupBarrier();
    if (lid == 0u) {
        var t = vec4<f32>(0.0);
        for (var k = 0u; k < subgroups; k = k + 1u) {
            t = t + red[k];
        }
        out[p] = likelihood_from_sums(t);
    }
}
