//! [`CpuPlan`]: a graph compiled for the CPU backend and fixed input shapes.
//!
//! Compilation validates the graph and its shapes ([`Graph::infer_shapes`]), folds it for
//! inference (BatchNorm into convs, activations into conv epilogues, dropout removed), and
//! assigns each node's output to a buffer slot with the shared liveness pass
//! ([`Liveness`]): a slot is returned to the free list after the
//! last node that reads it, and later nodes reuse free slots (best fit, grown at compile time).
//! Every slot and the convolution scratch are allocated once, at compile time. Graph outputs
//! are computed straight into the tensors `run` returns (no copy out of a slot), and graph
//! inputs are read in place.
//!
//! Dense 3×3 stride-1 convs with enough channels run as Winograd F(2×2, 3×3) ([`winograd`]):
//! their weights are transformed once, here.
//!
//! At batch 1 a concat's channel blocks are contiguous, so the values it joins are computed
//! straight into their block of the concat's slot ([`concat_homes`]): the concat itself only
//! copies the inputs that could not be placed there (graph inputs and outputs, a value already
//! placed in another concat, one listed twice).
//!
//! A pointwise conv runs fused with the depthwise conv feeding it ([`separable_pairs`]), and
//! with the resize feeding that ([`separable_resizes`]): the unit's bands compute their
//! resized input rows from the unresized tensor, so neither the resized tensor nor the
//! depthwise output is ever written. An add of such a unit's output and another value (a skip
//! connection) runs inside the unit ([`separable_skips`]): each band adds its rows of the other
//! value while they are in cache, so the unit's own output is never written either. So does a
//! 2×2 max-pool of a unit's output ([`separable_pools`]) and a 1×1 head with a few outputs
//! reading it ([`separable_heads`]): each band is pooled, or goes through the head, from the
//! worker's scratch.

use super::channel_max;
use super::conv::{self, ConvScratch, SeparableInput, UnitOutput};
use super::direct_conv;
use super::gating;
use super::ops;
use super::optimal_transport;
use super::panel_gemm::PackedWeights;
use super::pool;
use super::resize_rows::ResizeRows;
use super::transformer;
use super::winograd;
use super::zero_pad;
use crate::backend::Plan;
use crate::error::{Error, Result};
use crate::nn::graph::{Graph, Op};
use crate::nn::liveness::Liveness;
use crate::tensor::{Shape, Tensor};

/// A compiled graph for the CPU backend.
#[derive(Debug)]
pub struct CpuPlan {
    graph: Graph,
    shapes: Vec<Shape>,
    input_shapes: Vec<Shape>,
    output_shapes: Vec<Shape>,
    /// Where each node's output lives.
    storage: Vec<Storage>,
    /// Number of distinct computed graph-output nodes.
    fresh_count: usize,
    buffers: Vec<Vec<f32>>,
    scratch: ConvScratch,
    /// For a pointwise conv fused with the depthwise conv feeding it (`conv::separable_into`):
    /// that depthwise node, which is then never run on its own.
    fused_depthwise: Vec<Option<usize>>,
    /// For a pointwise conv in `fused_depthwise` whose depthwise conv reads a resize: that
    /// resize node and its taps; the resize is then never run on its own.
    fused_resize: Vec<Option<(usize, ResizeRows)>>,
    /// For an add of a fused separable unit's output and another value: that unit's pointwise
    /// node and the other value ([`separable_skips`]); the unit then runs inside the add.
    fused_skip: Vec<Option<(usize, usize)>>,
    /// For a 2×2 max-pool of a fused separable unit's output: that unit's pointwise node
    /// ([`separable_pools`]); the unit then runs inside the pool, its output never written.
    fused_pool: Vec<Option<usize>>,
    /// For a 1×1 head conv of a fused separable unit's output: that unit's pointwise node
    /// ([`separable_heads`]); the unit then runs inside the head, its output never written.
    fused_head: Vec<Option<usize>>,
    /// Depthwise and resize nodes run inside the pointwise conv that reads them, and fused
    /// units inside the add, pool or head that reads them.
    absorbed: Vec<bool>,
    /// For each node computed straight into a concat's slot: that concat and the offset (in
    /// `f32`s) of its block ([`concat_homes`]).
    homes: Vec<Option<(usize, usize)>>,
    /// For a conv run as Winograd F(2×2, 3×3): its transformed weights
    /// ([`winograd::transform_weights`]).
    winograd: Vec<Option<Vec<f32>>>,
    /// For a dense conv run without im2col: its packed weights
    /// ([`direct_conv::pack_weights`]).
    direct: Vec<Option<Vec<f32>>>,
    /// For a conv (or a separable unit's pointwise conv) whose products run on panels (AVX2 +
    /// FMA): its weights packed once ([`conv::panel_weights`], [`conv::separable_weights`]).
    panels: Vec<Option<Vec<PackedWeights>>>,
}

/// Where a node's value lives during a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Storage {
    /// Graph input `k`, read in place from the caller's tensor.
    Input(usize),
    /// `f32`s from `offset` on in intermediate buffer slot `slot`, shared over time with other
    /// nodes (`offset` is non-zero for a value placed in its block of a concat's slot).
    Slot { slot: usize, offset: usize },
    /// Graph output: a fresh buffer per run (index `j`), handed to the caller.
    Output(usize),
}

impl CpuPlan {
    /// Compiles `graph` (training or inference form) for inputs of exactly `input_shapes`.
    pub fn new(graph: &Graph, input_shapes: &[Shape]) -> Result<Self> {
        // The training form is checked first, so a malformed graph is refused before folding.
        graph.infer_shapes(input_shapes)?;
        let graph = graph.fold_for_inference()?;
        let shapes = graph.infer_shapes(input_shapes)?;
        let n = graph.nodes.len();
        let fused_depthwise = separable_pairs(&graph);
        let fused_resize = separable_resizes(&graph, &shapes, &fused_depthwise);
        let fused_skip = separable_skips(&graph, &shapes, &fused_depthwise);
        let fused_pool = separable_pools(&graph, &fused_depthwise);
        let fused_head = separable_heads(&graph, &fused_depthwise);
        let mut absorbed: Vec<bool> = (0..n).map(|i| fused_depthwise.contains(&Some(i))).collect();
        for &(r, _) in fused_resize.iter().flatten() {
            absorbed[r] = true;
        }
        for u in fused_skip
            .iter()
            .flatten()
            .map(|&(u, _)| u)
            .chain(fused_pool.iter().flatten().copied())
            .chain(fused_head.iter().flatten().copied())
        {
            absorbed[u] = true;
        }
        // The input a fused unit's depthwise conv reads (through a fused resize: its input).
        let unit_input = |id: usize| {
            fused_depthwise[id].map(|d| {
                let x = graph.nodes[d].inputs[0];
                fused_resize[id]
                    .as_ref()
                    .map_or(x, |&(rs, _)| graph.nodes[rs].inputs[0])
            })
        };
        // What node `id` reads: its inputs and a fused unit's input; an add with a fused unit,
        // the other value and the unit's input; a pool or head with a fused unit, the unit's
        // input.
        let reads = |id: usize| -> Vec<usize> {
            let (mut r, unit) = match (fused_skip[id], fused_pool[id].or(fused_head[id])) {
                (Some((u, k)), _) => (vec![k], u),
                (None, Some(u)) => (vec![], u),
                (None, None) => (graph.nodes[id].inputs.clone(), id),
            };
            r.extend(unit_input(unit));
            r
        };
        let liveness = Liveness::with_reads(&graph, false, reads);
        let homes = concat_homes(&graph, &shapes, &absorbed);
        let mut storage: Vec<Storage> = Vec::with_capacity(n);
        let mut fresh_count = 0;
        let mut sizes: Vec<usize> = Vec::new();
        let mut free: Vec<usize> = Vec::new();
        // Live values held by each slot (a concat's slot holds the concat and its placed inputs).
        let mut holders: Vec<usize> = Vec::new();
        // The slot of each concat, taken when its first placed input is computed.
        let mut concat_slot: Vec<Option<usize>> = vec![None; n];
        for (id, node) in graph.nodes.iter().enumerate() {
            if matches!(node.op, Op::Input { .. }) {
                let k = graph.inputs.iter().position(|&i| i == id).ok_or_else(|| {
                    Error::Invalid(format!("input node {id} '{}' not a graph input", node.name))
                })?;
                storage.push(Storage::Input(k));
            } else if graph.outputs.contains(&id) {
                storage.push(Storage::Output(fresh_count));
                fresh_count += 1;
            } else {
                // A placed value lives in its concat's slot; the concat reuses the slot its
                // first placed input took.
                let (owner, offset) = homes[id].unwrap_or((id, 0));
                let slot = match concat_slot[owner] {
                    Some(s) => s,
                    None => {
                        // An absorbed node is never written: its slot needs no room.
                        let need: usize = if absorbed[id] {
                            0
                        } else {
                            shapes[owner].iter().product()
                        };
                        let s = take_slot(&mut free, &mut sizes, need);
                        if holders.len() < sizes.len() {
                            holders.resize(sizes.len(), 0);
                        }
                        if owner != id {
                            concat_slot[owner] = Some(s);
                        }
                        s
                    }
                };
                holders[slot] += 1;
                storage.push(Storage::Slot { slot, offset });
            }
            // Release the slots whose last reader is this node (and dead values at once): a
            // slot is free once no live value is held in it.
            for &j in liveness.released_after(id) {
                if let Storage::Slot { slot, .. } = storage[j] {
                    holders[slot] -= 1;
                    if holders[slot] == 0 {
                        free.push(slot);
                    }
                }
            }
        }
        // One cache line more than asked, so each slot can start on a line (`slot_base`).
        let buffers = sizes
            .iter()
            .map(|&s| vec![0.0f32; s + LINE_FLOATS])
            .collect();
        let mut scratch = ConvScratch::new();
        let mut winograd = vec![None; n];
        let mut direct = vec![None; n];
        let mut panels = vec![None; n];
        for (id, node) in graph.nodes.iter().enumerate() {
            let xs = node.inputs.first().map(|&i| shapes[i]);
            match (&node.op, xs) {
                (Op::Conv2d(c), Some(xs))
                    if fused_depthwise[id].is_none()
                        && winograd::applies(c)
                        && (winograd::beats_direct(c) || !direct_conv::applies(c)) =>
                {
                    scratch.worker_buffers(winograd::Blocks::of(xs, c).scratch_floats());
                    winograd[id] = Some(winograd::transform_weights(c));
                }
                (Op::Conv2d(pw), Some(_)) if fused_depthwise[id].is_some() => {
                    let d = &graph.nodes[fused_depthwise[id].unwrap_or_default()];
                    if let Op::Conv2d(dw) = &d.op {
                        let resize = fused_resize[id].as_ref().map(|(_, rows)| rows);
                        let head = fused_head.iter().position(|&u| u == Some(id));
                        let output = match head.map(|h| &graph.nodes[h].op) {
                            Some(Op::Conv2d(head)) => UnitOutput::Head(head),
                            _ if fused_pool.contains(&Some(id)) => UnitOutput::Pooled,
                            _ => UnitOutput::Written,
                        };
                        scratch.reserve_separable(shapes[d.inputs[0]], resize, (dw, pw), output);
                        panels[id] = conv::separable_weights(pw).map(|w| vec![w]);
                    }
                }
                (Op::Conv2d(c), Some(xs)) if direct_conv::applies(c) => {
                    direct_conv::reserve(xs, c, &mut scratch);
                    direct[id] = Some(direct_conv::pack_weights(c));
                }
                (Op::Conv2d(c) | Op::Linear(c), Some(xs)) => {
                    scratch.reserve_conv2d(xs, c);
                    panels[id] = conv::panel_weights(xs, c, &scratch);
                }
                (Op::ConvTranspose2d(c), Some(xs)) => scratch.reserve_conv_transpose2d(xs, c),
                _ => {}
            }
        }
        let output_shapes = graph.outputs.iter().map(|&o| shapes[o]).collect();
        Ok(Self {
            input_shapes: input_shapes.to_vec(),
            output_shapes,
            graph,
            shapes,
            storage,
            fresh_count,
            buffers,
            scratch,
            fused_depthwise,
            fused_resize,
            fused_skip,
            fused_pool,
            fused_head,
            absorbed,
            homes,
            winograd,
            direct,
            panels,
        })
    }

    /// The folded (inference-form) graph the plan runs.
    pub fn graph(&self) -> &Graph {
        &self.graph
    }

    /// Number of intermediate buffers (fewer than nodes when liveness lets them be reused).
    pub fn buffer_count(&self) -> usize {
        self.buffers.len()
    }

    /// Total `f32`s held by the intermediate buffers.
    pub fn buffer_floats(&self) -> usize {
        self.buffers.iter().map(Vec::len).sum()
    }

    /// Total `f32`s held by the convolution scratch (im2col) buffers.
    pub fn scratch_floats(&self) -> usize {
        self.scratch.capacity()
    }
}

/// A free slot of at least `need` floats, best fit (the smallest that is large enough, else the
/// largest free one, grown), or a new slot.
fn take_slot(free: &mut Vec<usize>, sizes: &mut Vec<usize>, need: usize) -> usize {
    let pick = free
        .iter()
        .enumerate()
        .filter(|&(_, &s)| sizes[s] >= need)
        .min_by_key(|&(_, &s)| sizes[s])
        .or_else(|| free.iter().enumerate().max_by_key(|&(_, &s)| sizes[s]))
        .map(|(k, _)| k);
    let s = match pick {
        Some(k) => free.swap_remove(k),
        None => {
            sizes.push(0);
            sizes.len() - 1
        }
    };
    sizes[s] = sizes[s].max(need);
    s
}

/// For each node, the concat whose slot it is computed into and the offset of its block there
/// (in `f32`s): an input of a batch-1 concat that is an intermediate value (not a graph input
/// or output, not itself a concat, not an absorbed depthwise conv), listed once among that
/// concat's inputs and placed in no earlier concat. The concat must be an intermediate too.
fn concat_homes(graph: &Graph, shapes: &[Shape], absorbed: &[bool]) -> Vec<Option<(usize, usize)>> {
    let mut homes: Vec<Option<(usize, usize)>> = vec![None; graph.nodes.len()];
    for (c, node) in graph.nodes.iter().enumerate() {
        if !matches!(node.op, Op::Concat) || shapes[c][0] != 1 || graph.outputs.contains(&c) {
            continue;
        }
        let mut offset = 0;
        for &i in &node.inputs {
            let placeable = !matches!(graph.nodes[i].op, Op::Input { .. } | Op::Concat)
                && !graph.outputs.contains(&i)
                && !absorbed[i]
                && homes[i].is_none()
                && node.inputs.iter().filter(|&&j| j == i).count() == 1;
            if placeable {
                homes[i] = Some((c, offset));
            }
            offset += shapes[i].iter().product::<usize>();
        }
    }
    homes
}

/// For each pointwise conv of `fused_depthwise`, the resize it absorbs with its taps: the
/// depthwise conv's input when that is a resize read by nothing else and not a graph output.
fn separable_resizes(
    graph: &Graph,
    shapes: &[Shape],
    fused_depthwise: &[Option<usize>],
) -> Vec<Option<(usize, ResizeRows)>> {
    let readers = graph.reader_counts();
    fused_depthwise
        .iter()
        .map(|d| {
            let r = graph.nodes[(*d)?].inputs[0];
            match &graph.nodes[r].op {
                Op::Resize { mode, .. } if readers[r] == 1 && !graph.outputs.contains(&r) => {
                    let ([.., h, w], [.., oh, ow]) = (shapes[graph.nodes[r].inputs[0]], shapes[r]);
                    Some((r, ResizeRows::new(*mode, (h, w), (oh, ow))))
                }
                _ => None,
            }
        })
        .collect()
}

/// For each add, the separable unit it absorbs and the value it adds to the unit's output: one
/// input of the add is a fused unit's pointwise conv ([`separable_pairs`]) read by nothing else
/// and not a graph output, the other is another value of the same shape.
fn separable_skips(
    graph: &Graph,
    shapes: &[Shape],
    fused_depthwise: &[Option<usize>],
) -> Vec<Option<(usize, usize)>> {
    let readers = graph.reader_counts();
    let unit =
        |u: usize| fused_depthwise[u].is_some() && readers[u] == 1 && !graph.outputs.contains(&u);
    graph
        .nodes
        .iter()
        .enumerate()
        .map(|(id, node)| match (&node.op, node.inputs.as_slice()) {
            (Op::Add, &[a, b]) if a != b && shapes[a] == shapes[id] && shapes[b] == shapes[id] => {
                if unit(a) {
                    Some((a, b))
                } else if unit(b) {
                    Some((b, a))
                } else {
                    None
                }
            }
            _ => None,
        })
        .collect()
}

/// For each 2×2 max-pool, the separable unit it absorbs: its input is a fused unit's pointwise
/// conv ([`separable_pairs`]) read by nothing else and not a graph output (WNet's encoder levels
/// at full resolution, where that output would be written and read back only to be pooled).
fn separable_pools(graph: &Graph, fused_depthwise: &[Option<usize>]) -> Vec<Option<usize>> {
    let readers = graph.reader_counts();
    graph
        .nodes
        .iter()
        .map(|node| match (&node.op, node.inputs.as_slice()) {
            (Op::MaxPool2x2, &[u])
                if fused_depthwise[u].is_some()
                    && readers[u] == 1
                    && !graph.outputs.contains(&u) =>
            {
                Some(u)
            }
            _ => None,
        })
        .collect()
}

/// For each 1×1 conv with a few outputs ([`conv::head_applies`]), the separable unit it absorbs:
/// its input is a fused unit's pointwise conv read by nothing else and not a graph output (the
/// UNet, WNet and LNSeg heads, which on their own read the unit's whole output back from memory).
fn separable_heads(graph: &Graph, fused_depthwise: &[Option<usize>]) -> Vec<Option<usize>> {
    let readers = graph.reader_counts();
    graph
        .nodes
        .iter()
        .enumerate()
        .map(|(id, node)| match (&node.op, node.inputs.as_slice()) {
            (Op::Conv2d(head), &[u])
                if fused_depthwise[id].is_none()
                    && conv::head_applies(head)
                    && fused_depthwise[u].is_some()
                    && readers[u] == 1
                    && !graph.outputs.contains(&u) =>
            {
                Some(u)
            }
            _ => None,
        })
        .collect()
}

/// For each node, the depthwise conv it absorbs: a pointwise conv whose only input is a
/// depthwise conv read by nothing else and not a graph output ([`conv::separable_pair`]).
fn separable_pairs(graph: &Graph) -> Vec<Option<usize>> {
    let readers = graph.reader_counts();
    graph
        .nodes
        .iter()
        .map(|node| match (&node.op, node.inputs.as_slice()) {
            (Op::Conv2d(pw), &[d]) => match &graph.nodes[d].op {
                Op::Conv2d(dw)
                    if readers[d] == 1
                        && !graph.outputs.contains(&d)
                        && conv::separable_pair(dw, pw) =>
                {
                    Some(d)
                }
                _ => None,
            },
            _ => None,
        })
        .collect()
}

impl Plan for CpuPlan {
    fn input_shapes(&self) -> &[Shape] {
        &self.input_shapes
    }

    fn output_shapes(&self) -> &[Shape] {
        &self.output_shapes
    }

    fn run(&mut self, inputs: &[&Tensor]) -> Result<Vec<Tensor>> {
        self.run_timed(inputs, None)
    }
}

/// One node's share of a profiled run ([`CpuPlan::profile`]).
#[derive(Clone, Debug, serde::Serialize)]
pub struct NodeProfile {
    /// The node's name in the folded graph (a fused separable pair: the pointwise conv's, with
    /// the depthwise conv's name and that of a fused resize before it, and that of an add it
    /// runs inside after it, joined by `+`).
    pub name: String,
    /// What the node computes, e.g. `conv2d 5×5/2 64→128`, `resize` or
    /// `resize + depthwise 3×3/1 + pointwise 64→32`.
    pub op: String,
    /// Its output shape.
    pub shape: Shape,
    /// Median wall milliseconds over the profiled runs.
    pub ms: f64,
}

impl CpuPlan {
    /// Runs the plan `runs` times (after one untimed run) timing every node it executes, and
    /// returns the nodes in execution order with their median milliseconds: where a model's time
    /// goes (`fusionseg bench models --profile`).
    pub fn profile(&mut self, inputs: &[&Tensor], runs: usize) -> Result<Vec<NodeProfile>> {
        self.run_timed(inputs, None)?;
        let executed: Vec<usize> = (0..self.graph.nodes.len())
            .filter(|&id| !self.absorbed[id] && !matches!(self.storage[id], Storage::Input(_)))
            .collect();
        let mut samples = vec![Vec::with_capacity(runs); self.graph.nodes.len()];
        for _ in 0..runs.max(1) {
            let mut times = vec![0.0; self.graph.nodes.len()];
            self.run_timed(inputs, Some(&mut times))?;
            for &id in &executed {
                samples[id].push(times[id]);
            }
        }
        Ok(executed
            .into_iter()
            .map(|id| {
                let unit = self.fused_skip[id]
                    .map(|(u, _)| u)
                    .or(self.fused_pool[id])
                    .or(self.fused_head[id]);
                let (name, op) = match unit {
                    Some(unit) => {
                        let (name, op) = self.label(unit);
                        let node = &self.graph.nodes[id];
                        (
                            format!("{name}+{}", node.name),
                            format!("{op} + {}", node.op.kind()),
                        )
                    }
                    None => self.label(id),
                };
                NodeProfile {
                    name,
                    op,
                    shape: self.shapes[id],
                    ms: crate::bench::median(&mut samples[id]),
                }
            })
            .collect())
    }

    /// Node `id`'s name and what it computes, with the nodes it absorbs ([`NodeProfile`]).
    fn label(&self, id: usize) -> (String, String) {
        let node = &self.graph.nodes[id];
        let mut name = match self.fused_depthwise[id] {
            Some(d) => format!("{}+{}", self.graph.nodes[d].name, node.name),
            None => node.name.clone(),
        };
        let mut op = op_label(
            &node.op,
            self.fused_depthwise[id].map(|d| &self.graph.nodes[d].op),
        );
        if self.winograd[id].is_some() {
            op.push_str(" (Winograd)");
        } else if self.direct[id].is_some() {
            op.push_str(" (direct)");
        }
        if let Some((r, _)) = &self.fused_resize[id] {
            name = format!("{}+{name}", self.graph.nodes[*r].name);
            op = format!("resize + {op}");
        }
        (name, op)
    }

    /// [`Plan::run`], adding each executed node's wall milliseconds to `times[id]` when given.
    ///
    /// The nodes run on one of rayon's workers ([`rayon::scope`]), so each node's parallel loop
    /// starts on a worker. From any other thread, every loop would wake the pool from outside
    /// and put the calling thread to sleep until the loop ends: two context switches per loop,
    /// a long tail on a busy machine.
    fn run_timed(
        &mut self,
        inputs: &[&Tensor],
        times: Option<&mut Vec<f64>>,
    ) -> Result<Vec<Tensor>> {
        rayon::scope(|_| self.run_nodes(inputs, times))
    }

    /// [`Self::run_timed`] on the current thread.
    fn run_nodes(
        &mut self,
        inputs: &[&Tensor],
        mut times: Option<&mut Vec<f64>>,
    ) -> Result<Vec<Tensor>> {
        if inputs.len() != self.input_shapes.len() {
            return Err(Error::Shape(format!(
                "plan run: {} inputs given, the plan was compiled for {} ({:?})",
                inputs.len(),
                self.input_shapes.len(),
                self.input_shapes
            )));
        }
        for (k, (t, &want)) in inputs.iter().zip(&self.input_shapes).enumerate() {
            if t.shape() != want {
                let name = &self.graph.nodes[self.graph.inputs[k]].name;
                return Err(Error::Shape(format!(
                    "plan run: input {k} ('{name}') has shape {:?}, the plan was compiled for {want:?}",
                    t.shape()
                )));
            }
        }
        let mut scratch = std::mem::take(&mut self.scratch);
        // The slots are read and written through their base pointers only, so a node can
        // write its block of a concat's slot while it reads other blocks of the same slot.
        let mut buffers = std::mem::take(&mut self.buffers);
        let slots = Slots(buffers.iter_mut().map(|b| slot_base(b)).collect());
        let mut fresh: Vec<Vec<f32>> = Vec::with_capacity(self.fresh_count);
        for id in 0..self.graph.nodes.len() {
            if self.absorbed[id] {
                continue;
            }
            let len: usize = self.shapes[id].iter().product();
            let start = times.is_some().then(std::time::Instant::now);
            match self.storage[id] {
                Storage::Input(_) => {}
                Storage::Slot { slot, offset } => {
                    // SAFETY: the slot holds `offset + len` floats (sized at compile time), and
                    // no value the node reads overlaps this range: a value in the same slot is
                    // either dead (released before this node's slot was taken) or another
                    // block of the same concat (`concat_homes`: disjoint channel ranges).
                    let out =
                        unsafe { std::slice::from_raw_parts_mut(slots.0[slot].add(offset), len) };
                    self.exec(id, inputs, &slots, &fresh, out, &mut scratch);
                }
                Storage::Output(j) => {
                    debug_assert_eq!(j, fresh.len());
                    let mut out = vec![0.0f32; len];
                    self.exec(id, inputs, &slots, &fresh, &mut out, &mut scratch);
                    fresh.push(out);
                }
            }
            if let (Some(times), Some(start)) = (times.as_deref_mut(), start) {
                times[id] += start.elapsed().as_secs_f64() * 1e3;
            }
        }
        drop(slots);
        self.buffers = buffers;
        self.scratch = scratch;
        let mut fresh: Vec<Option<Vec<f32>>> = fresh.into_iter().map(Some).collect();
        let mut result = Vec::with_capacity(self.graph.outputs.len());
        for &o in &self.graph.outputs {
            let data = match self.storage[o] {
                Storage::Output(j) => match fresh[j].take() {
                    Some(v) => v,
                    // The same node listed twice among the outputs.
                    None => result
                        .iter()
                        .zip(&self.graph.outputs)
                        .find(|&(_, &prev)| prev == o)
                        .map(|(t, _): (&Tensor, _)| t.data().to_vec())
                        .expect("an earlier output holds this node"),
                },
                // A graph input passed through; outputs never live in a slot (compile gives
                // every non-input output its own `Storage::Output`).
                Storage::Input(k) => inputs[k].data().to_vec(),
                Storage::Slot { .. } => unreachable!("graph output {o} placed in a slot"),
            };
            result.push(Tensor::new(self.shapes[o], data)?);
        }
        Ok(result)
    }
}

/// [`NodeProfile::op`]: the op's kind, and for a convolution its kernel, stride and channels
/// (`depthwise` is the depthwise conv a pointwise conv absorbed).
fn op_label(op: &Op, depthwise: Option<&Op>) -> String {
    let conv = |c: &crate::nn::graph::Conv2d| {
        let [oc, icg, kh, kw] = c.weight.shape();
        (
            format!("{kh}×{kw}/{}", c.stride),
            icg * c.groups,
            oc,
            icg == 1 && c.groups > 1,
        )
    };
    match (op, depthwise) {
        (Op::Conv2d(pw), Some(Op::Conv2d(dw))) => {
            let ((k, ..), (_, ic, oc, _)) = (conv(dw), conv(pw));
            format!("depthwise {k} + pointwise {ic}→{oc}")
        }
        (Op::Conv2d(c), _) => {
            let (k, ic, oc, depthwise) = conv(c);
            let kind = if depthwise { "depthwise" } else { "conv2d" };
            format!("{kind} {k} {ic}→{oc}")
        }
        (other, _) => other.kind().to_string(),
    }
}

/// Base pointers of a plan's slots during one run (see [`CpuPlan::run`]).
struct Slots(Vec<*mut f32>);

/// `f32`s per 64-byte cache line.
const LINE_FLOATS: usize = 16;

/// Where a slot's values start in its buffer (allocated [`LINE_FLOATS`] longer): the first
/// cache-line boundary, so the values of planes whose size is a multiple of a line start on
/// one (the convs' non-temporal stores need that).
fn slot_base(buffer: &mut [f32]) -> *mut f32 {
    let skip = buffer.as_ptr().align_offset(64).min(LINE_FLOATS);
    buffer[skip..].as_mut_ptr()
}

impl CpuPlan {
    /// The current value of node `id` (a graph input, its range of a slot, or an output).
    fn value<'a>(
        &'a self,
        id: usize,
        inputs: &[&'a Tensor],
        slots: &'a Slots,
        fresh: &'a [Vec<f32>],
    ) -> &'a [f32] {
        let len: usize = self.shapes[id].iter().product();
        match self.storage[id] {
            Storage::Input(k) => inputs[k].data(),
            // SAFETY: the range lies in the slot (sized at compile time) and is only written by
            // the node that computes it, which runs before every reader.
            Storage::Slot { slot, offset } => unsafe {
                std::slice::from_raw_parts(slots.0[slot].add(offset), len)
            },
            Storage::Output(j) => &fresh[j],
        }
    }

    /// Runs the fused separable unit of pointwise node `id` into `out`, adding `skip` if any,
    /// its bands going to `output`.
    fn exec_separable<'a>(
        &'a self,
        id: usize,
        (skip, output): (Option<&'a [f32]>, UnitOutput<'a>),
        value: &dyn Fn(usize) -> &'a [f32],
        out: &mut [f32],
        scratch: &mut ConvScratch,
    ) {
        let d = &self.graph.nodes[self.fused_depthwise[id].unwrap_or_default()];
        let (Op::Conv2d(dw), Op::Conv2d(pw)) = (&d.op, &self.graph.nodes[id].op) else {
            return;
        };
        let (x, resize) = match &self.fused_resize[id] {
            Some((r, rows)) => (
                self.graph.nodes[*r].inputs[0],
                Some((rows, self.shapes[*r])),
            ),
            None => (d.inputs[0], None),
        };
        let input = SeparableInput {
            x: value(x),
            xs: self.shapes[x],
            resize,
            skip,
            output,
        };
        let packed = self.panels[id].as_deref().and_then(<[_]>::first);
        conv::separable_into(input, (dw, pw), packed, out, scratch);
    }

    /// Runs node `id` into `out` (its range of a slot, or a fresh output buffer).
    fn exec(
        &self,
        id: usize,
        inputs: &[&Tensor],
        slots: &Slots,
        fresh: &[Vec<f32>],
        out: &mut [f32],
        scratch: &mut ConvScratch,
    ) {
        let value = |i: usize| self.value(i, inputs, slots, fresh);
        let node = &self.graph.nodes[id];
        let src = node.inputs.first().copied();
        let xs = src.map(|i| self.shapes[i]);
        match &node.op {
            Op::Input { .. } => {}
            Op::Conv2d(_) if self.fused_depthwise[id].is_some() => {
                self.exec_separable(id, (None, UnitOutput::Written), &value, out, scratch)
            }
            Op::Conv2d(head) if self.fused_head[id].is_some() => {
                let unit = self.fused_head[id].unwrap_or_default();
                let output = UnitOutput::Head(head);
                self.exec_separable(unit, (None, output), &value, out, scratch)
            }
            Op::Add if self.fused_skip[id].is_some() => {
                let (unit, skip) = self.fused_skip[id].unwrap_or_default();
                let output = UnitOutput::Written;
                self.exec_separable(unit, (Some(value(skip)), output), &value, out, scratch)
            }
            Op::MaxPool2x2 if self.fused_pool[id].is_some() => {
                let unit = self.fused_pool[id].unwrap_or_default();
                self.exec_separable(unit, (None, UnitOutput::Pooled), &value, out, scratch)
            }
            Op::Conv2d(c) => {
                let x = value(src.unwrap());
                let xs = xs.unwrap();
                match (&self.winograd[id], &self.direct[id]) {
                    (Some(u), _) => winograd::conv2d_into(x, xs, c, u, out, scratch),
                    (None, Some(packed)) => {
                        direct_conv::conv2d_into(x, xs, c, packed, scratch, out)
                    }
                    (None, None) => {
                        let packed = self.panels[id].as_deref();
                        conv::conv2d_packed_into(x, xs, c, packed, out, scratch)
                    }
                }
            }
            Op::ConvTranspose2d(c) => {
                let x = value(src.unwrap());
                conv::conv_transpose2d_into(x, xs.unwrap(), c, out, scratch);
            }
            Op::BatchNorm(bn) => ops::batch_norm_into(value(src.unwrap()), xs.unwrap(), bn, out),
            Op::Activation(a) => ops::activation_into(value(src.unwrap()), *a, out),
            Op::Affine { scale, shift } => {
                ops::affine_into(value(src.unwrap()), *scale, *shift, out)
            }
            Op::MaxPool2x2 => ops::max_pool2x2_into(value(src.unwrap()), xs.unwrap(), out),
            Op::Resize { mode, .. } => {
                let os = self.shapes[id];
                ops::resize_into(value(src.unwrap()), xs.unwrap(), *mode, out, os)
            }
            Op::Concat => {
                // The inputs computed into their blocks are in place already (and not read:
                // their ranges are part of `out`).
                let parts: Vec<(Option<&[f32]>, Shape)> = node
                    .inputs
                    .iter()
                    .map(|&i| {
                        let placed = self.homes[i].is_some_and(|(c, _)| c == id);
                        ((!placed).then(|| value(i)), self.shapes[i])
                    })
                    .collect();
                ops::concat_unplaced_into(&parts, out);
            }
            Op::Add => {
                let a = value(node.inputs[0]);
                let b = value(node.inputs[1]);
                ops::add_into(a, b, out);
            }
            Op::Softmax => ops::softmax_channels_into(value(src.unwrap()), xs.unwrap(), out),
            Op::Dropout { .. } => out.copy_from_slice(value(src.unwrap())),
            Op::Linear(c) => {
                let x = value(src.unwrap());
                let packed = self.panels[id].as_deref();
                conv::conv2d_packed_into(x, xs.unwrap(), c, packed, out, scratch);
            }
            Op::LayerNorm(ln) => {
                transformer::layer_norm_into(value(src.unwrap()), xs.unwrap(), ln, out)
            }
            Op::Gelu => transformer::gelu_into(value(src.unwrap()), out),
            Op::Attention { heads } => {
                let kv = node.inputs[1];
                let (qv, kvv) = (value(node.inputs[0]), value(kv));
                transformer::attention_into(qv, xs.unwrap(), kvv, self.shapes[kv], *heads, out)
            }
            Op::Slice { start, .. } => {
                transformer::slice_into(value(src.unwrap()), xs.unwrap(), *start, out)
            }
            Op::ChannelAttention { heads } => {
                let kv = node.inputs[1];
                let (qv, kvv) = (value(node.inputs[0]), value(kv));
                let kvs = self.shapes[kv];
                transformer::channel_attention_into(qv, xs.unwrap(), kvv, kvs, *heads, out)
            }
            Op::GlobalAvgPool => {
                gating::global_avg_pool_into(value(src.unwrap()), xs.unwrap(), out)
            }
            Op::GlobalMaxPool => {
                gating::global_max_pool_into(value(src.unwrap()), xs.unwrap(), out);
            }
            Op::BroadcastMul | Op::BroadcastAdd => {
                let kind = match node.op {
                    Op::BroadcastMul => gating::BroadcastKind::Mul,
                    _ => gating::BroadcastKind::Add,
                };
                let (a, b) = (node.inputs[0], node.inputs[1]);
                let (sa, sb) = (self.shapes[a], self.shapes[b]);
                gating::broadcast_into(kind, value(a), sa, value(b), sb, out, self.shapes[id]);
            }
            &Op::MaxPool2d {
                kernel,
                stride,
                padding,
            } => {
                let win = pool::PoolWindow {
                    kernel,
                    stride,
                    padding,
                };
                let (x, os) = (value(src.unwrap()), self.shapes[id]);
                pool::max_pool2d_into(x, xs.unwrap(), win, out, None, os);
            }
            Op::ChannelMax => {
                channel_max::channel_max_into(value(src.unwrap()), xs.unwrap(), out);
            }
            &Op::ZeroPad2d {
                left,
                right,
                top,
                bottom,
            } => {
                let pads = zero_pad::Pads {
                    left,
                    right,
                    top,
                    bottom,
                };
                zero_pad::zero_pad2d_into(value(src.unwrap()), xs.unwrap(), pads, out);
            }
            Op::OptimalTransport(ot) => {
                let (a, b) = (node.inputs[0], node.inputs[1]);
                let (sa, sb) = (self.shapes[a], self.shapes[b]);
                optimal_transport::optimal_transport_into(value(a), sa, value(b), sb, ot, out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::backend::compare::compare;
    use crate::nn::graph::{Activation, Conv2d, ResizeMode, SizeRef};

    fn conv(ic: usize, oc: usize, k: usize, seed: u64, activation: Activation) -> Op {
        grouped_conv(ic, oc, k, 1, seed, activation)
    }

    fn grouped_conv(ic: usize, oc: usize, k: usize, groups: usize, seed: u64, a: Activation) -> Op {
        Op::Conv2d(Conv2d {
            weight: Tensor::random([oc, ic / groups, k, k], seed, -0.5, 0.5),
            bias: Some((0..oc).map(|o| o as f32 * 0.03 - 0.1).collect()),
            stride: 1,
            padding: k / 2,
            groups,
            activation: a,
            dilation: 1,
        })
    }

    /// Every node of `plan`'s folded graph run alone with the checked ops: the unfused result.
    fn reference(plan: &CpuPlan, inputs: &[&Tensor]) -> Vec<Tensor> {
        let g = plan.graph();
        let mut vals: Vec<Tensor> = Vec::new();
        for (id, node) in g.nodes.iter().enumerate() {
            let x = |k: usize| &vals[node.inputs[k]];
            let v = match &node.op {
                Op::Input { .. } => inputs[g.inputs.iter().position(|&i| i == id).unwrap()].clone(),
                Op::Conv2d(c) => ops::conv2d(x(0), c).unwrap(),
                Op::MaxPool2x2 => ops::max_pool2x2(x(0)).unwrap(),
                Op::Resize { mode, .. } => {
                    let [_, _, h, w] = plan.shapes[id];
                    ops::resize(x(0), *mode, h, w).unwrap()
                }
                Op::Concat => {
                    let parts: Vec<&Tensor> = node.inputs.iter().map(|&i| &vals[i]).collect();
                    ops::concat(&parts).unwrap()
                }
                Op::Add => ops::add(x(0), x(1)).unwrap(),
                op => panic!("reference: {} not covered", op.kind()),
            };
            vals.push(v);
        }
        g.outputs.iter().map(|&o| vals[o].clone()).collect()
    }

    /// Runs `plan` with every slot NaN-filled first (a block the run forgets to write shows)
    /// and checks each output against the unfused reference (the tolerance of the separable
    /// conv's own test: the fused depthwise → pointwise product sums in another order).
    fn assert_matches_reference(plan: &mut CpuPlan, inputs: &[&Tensor]) {
        for b in &mut plan.buffers {
            b.fill(f32::NAN);
        }
        let want = reference(plan, inputs);
        let got = plan.run(inputs).unwrap();
        for (k, (g, w)) in got.iter().zip(&want).enumerate() {
            assert_eq!(g.shape(), w.shape(), "output {k}");
            compare(
                &format!("output {k}"),
                &w.shape(),
                g.data(),
                w.data(),
                1e-5,
                1e-4,
            )
            .unwrap();
        }
    }

    /// Resizes computed band by band inside the separable unit that reads them, on odd sizes:
    /// bilinear to a skip's size (not quite ×2) from a max-pooled map, nearest ×2 into a
    /// stride-2 depthwise conv, align-corners bilinear of a graph input to a fixed size, a
    /// downscale; a resize that another node reads too and one feeding a dense conv stay
    /// unfused. Batch 1 (outputs placed in a concat) and 3.
    #[test]
    fn resizes_fused_into_separable_units_match_reference() {
        let relu = Activation::Relu;
        let strided = |c: usize, seed: u64| match grouped_conv(c, c, 3, c, seed, relu) {
            Op::Conv2d(conv) => Op::Conv2d(Conv2d { stride: 2, ..conv }),
            _ => unreachable!(),
        };
        let resize = |mode, size| Op::Resize { mode, size };
        let mut g = Graph::new();
        let x = g.input("x", 3);
        let a = g.push("a", conv(3, 6, 3, 1, relu), vec![x]);
        let lo = g.push("lo", Op::MaxPool2x2, vec![a]);
        let r1 = g.push(
            "r1",
            resize(ResizeMode::Bilinear, SizeRef::Like(a)),
            vec![lo],
        );
        let dw1 = g.push("dw1", grouped_conv(6, 6, 3, 6, 2, relu), vec![r1]);
        let pw1 = g.push("pw1", conv(6, 4, 1, 3, relu), vec![dw1]);
        let r2 = g.push(
            "r2",
            resize(ResizeMode::Nearest, SizeRef::Scale(2)),
            vec![lo],
        );
        let dw2 = g.push("dw2", strided(6, 4), vec![r2]);
        let pw2 = g.push("pw2", conv(6, 5, 1, 5, Activation::None), vec![dw2]);
        let fixed = SizeRef::Fixed(13, 11);
        let r3 = g.push(
            "r3",
            resize(ResizeMode::BilinearAlignCorners, fixed),
            vec![x],
        );
        let dw3 = g.push("dw3", grouped_conv(3, 3, 3, 3, 6, relu), vec![r3]);
        let pw3 = g.push("pw3", conv(3, 2, 1, 7, relu), vec![dw3]);
        let r4 = g.push("r4", resize(ResizeMode::Bilinear, fixed), vec![lo]);
        let dw4 = g.push("dw4", grouped_conv(6, 6, 3, 6, 8, relu), vec![r4]);
        let pw4 = g.push("pw4", conv(6, 3, 1, 9, relu), vec![dw4]);
        let r5 = g.push(
            "r5",
            resize(ResizeMode::Bilinear, SizeRef::Fixed(5, 4)),
            vec![a],
        );
        let dw5 = g.push("dw5", grouped_conv(6, 6, 3, 6, 10, relu), vec![r5]);
        let pw5 = g.push("pw5", conv(6, 2, 1, 11, relu), vec![dw5]);
        let r6 = g.push(
            "r6",
            resize(ResizeMode::Nearest, SizeRef::Like(a)),
            vec![lo],
        );
        let d6 = g.push("d6", conv(6, 3, 3, 12, relu), vec![r6]);
        let cat = g.push("cat", Op::Concat, vec![pw1, pw3, pw4, r4, d6]);
        let out = g.push("out", conv(18, 3, 1, 13, Activation::None), vec![cat]);
        g.output(out);
        g.output(pw2);
        g.output(pw5);
        for n in [1, 3] {
            let xt = Tensor::random([n, 3, 13, 11], 14, -1.0, 1.0);
            let mut plan = CpuPlan::new(&g, &[xt.shape()]).unwrap();
            let fused: Vec<usize> = plan.fused_resize.iter().flatten().map(|f| f.0).collect();
            assert_eq!(fused, [r1, r2, r3, r5], "batch {n}");
            assert!(plan.absorbed[r1] && !plan.absorbed[r4] && !plan.absorbed[r6]);
            assert_matches_reference(&mut plan, &[&xt]);
        }
    }

    /// Adds of a separable unit and another value run inside the unit (a skip connection, as
    /// in LNSeg's decoder), with the unit on either side of the add, through a fused resize, on
    /// odd sizes; an add whose unit is also read elsewhere, or of two units' outputs where one
    /// is a graph output, keeps its own node.
    #[test]
    fn adds_of_a_separable_unit_run_inside_it_and_match_reference() {
        let relu = Activation::Relu;
        let mut g = Graph::new();
        let x = g.input("x", 4);
        let a = g.push("a", conv(4, 6, 3, 1, relu), vec![x]);
        let dw1 = g.push("dw1", grouped_conv(6, 6, 3, 6, 2, relu), vec![a]);
        let pw1 = g.push("pw1", conv(6, 6, 1, 3, relu), vec![dw1]);
        let add1 = g.push("add1", Op::Add, vec![pw1, a]);
        let lo = g.push("lo", Op::MaxPool2x2, vec![add1]);
        let resize = Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Like(a),
        };
        let r = g.push("r", resize, vec![lo]);
        let dw2 = g.push("dw2", grouped_conv(6, 6, 3, 6, 4, relu), vec![r]);
        let pw2 = g.push("pw2", conv(6, 6, 1, 5, Activation::None), vec![dw2]);
        let add2 = g.push("add2", Op::Add, vec![add1, pw2]);
        let dw3 = g.push("dw3", grouped_conv(6, 6, 3, 6, 6, relu), vec![add2]);
        let pw3 = g.push("pw3", conv(6, 6, 1, 7, relu), vec![dw3]);
        let add3 = g.push("add3", Op::Add, vec![pw3, add2]);
        let twice = g.push("twice", Op::Add, vec![pw3, add3]);
        g.output(twice);
        for n in [1, 2] {
            let xt = Tensor::random([n, 4, 13, 11], 8, -1.0, 1.0);
            let mut plan = CpuPlan::new(&g, &[xt.shape()]).unwrap();
            assert_eq!(plan.fused_skip[add1], Some((pw1, a)));
            assert_eq!(plan.fused_skip[add2], Some((pw2, add1)));
            assert_eq!(plan.fused_resize[pw2].as_ref().map(|f| f.0), Some(r));
            // pw3 is read by add3 and by twice: neither add absorbs it.
            assert_eq!(
                (plan.fused_skip[add3], plan.fused_skip[twice]),
                (None, None)
            );
            assert!(plan.absorbed[pw1] && plan.absorbed[pw2] && !plan.absorbed[pw3]);
            assert_matches_reference(&mut plan, &[&xt]);
        }
    }

    /// 2×2 max-pools of a separable unit run inside the unit (WNet's encoders), through a
    /// fused resize and on odd sizes (the odd last row and column dropped); a pool whose unit
    /// is also read elsewhere, or is a graph output, keeps its own node.
    #[test]
    fn pools_of_a_separable_unit_run_inside_it_and_match_reference() {
        let relu = Activation::Relu;
        let mut g = Graph::new();
        let x = g.input("x", 4);
        let a = g.push("a", conv(4, 6, 3, 1, relu), vec![x]);
        let dw1 = g.push("dw1", grouped_conv(6, 6, 3, 6, 2, relu), vec![a]);
        let pw1 = g.push("pw1", conv(6, 7, 1, 3, relu), vec![dw1]);
        let pool1 = g.push("pool1", Op::MaxPool2x2, vec![pw1]);
        let resize = Op::Resize {
            mode: ResizeMode::Nearest,
            size: SizeRef::Like(a),
        };
        let r = g.push("r", resize, vec![pool1]);
        let dw2 = g.push("dw2", grouped_conv(7, 7, 3, 7, 4, relu), vec![r]);
        let pw2 = g.push("pw2", conv(7, 5, 1, 5, Activation::None), vec![dw2]);
        let pool2 = g.push("pool2", Op::MaxPool2x2, vec![pw2]);
        let dw3 = g.push("dw3", grouped_conv(5, 5, 3, 5, 6, relu), vec![pool2]);
        let pw3 = g.push("pw3", conv(5, 5, 1, 7, relu), vec![dw3]);
        let pool3 = g.push("pool3", Op::MaxPool2x2, vec![pw3]);
        let dw4 = g.push("dw4", grouped_conv(5, 5, 3, 5, 8, relu), vec![pool3]);
        let pw4 = g.push("pw4", conv(5, 5, 1, 9, relu), vec![dw4]);
        let pool4 = g.push("pool4", Op::MaxPool2x2, vec![pw4]);
        let twice = g.push("twice", Op::Add, vec![pw3, pw3]);
        g.output(pool3);
        g.output(twice);
        g.output(pool4);
        g.output(pw4);
        for (n, h, w) in [(1, 27, 21), (2, 36, 16)] {
            let xt = Tensor::random([n, 4, h, w], 8, -1.0, 1.0);
            let mut plan = CpuPlan::new(&g, &[xt.shape()]).unwrap();
            assert_eq!(plan.fused_pool[pool1], Some(pw1));
            assert_eq!(plan.fused_pool[pool2], Some(pw2));
            assert_eq!(plan.fused_resize[pw2].as_ref().map(|f| f.0), Some(r));
            // pw3 is read twice, pw4 is a graph output.
            assert_eq!(
                (plan.fused_pool[pool3], plan.fused_pool[pool4]),
                (None, None)
            );
            assert!(plan.absorbed[pw1] && plan.absorbed[pw2] && !plan.absorbed[pw3]);
            assert_matches_reference(&mut plan, &[&xt]);
        }
    }

    /// 1×1 heads of up to four outputs run inside the separable unit they read (the UNet, WNet
    /// and LNSeg heads), through a fused resize too, on odd sizes and batch 2; a head whose
    /// unit is also read elsewhere or is a graph output, and one with five outputs, keep their
    /// own nodes.
    #[test]
    fn heads_of_a_separable_unit_run_inside_it_and_match_reference() {
        let relu = Activation::Relu;
        let mut g = Graph::new();
        let x = g.input("x", 3);
        let a = g.push("a", conv(3, 6, 3, 1, relu), vec![x]);
        let dw1 = g.push("dw1", grouped_conv(6, 6, 3, 6, 2, relu), vec![a]);
        let pw1 = g.push("pw1", conv(6, 8, 1, 3, relu), vec![dw1]);
        let head1 = g.push("head1", conv(8, 1, 1, 4, Activation::Sigmoid), vec![pw1]);
        let pool = g.push("pool", Op::MaxPool2x2, vec![a]);
        let resize = Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Like(a),
        };
        let r = g.push("r", resize, vec![pool]);
        let dw2 = g.push("dw2", grouped_conv(6, 6, 3, 6, 5, relu), vec![r]);
        let pw2 = g.push("pw2", conv(6, 7, 1, 6, relu), vec![dw2]);
        let head2 = g.push("head2", conv(7, 4, 1, 7, Activation::None), vec![pw2]);
        let dw3 = g.push("dw3", grouped_conv(6, 6, 3, 6, 8, relu), vec![a]);
        let pw3 = g.push("pw3", conv(6, 5, 1, 9, relu), vec![dw3]);
        let head3 = g.push("head3", conv(5, 2, 1, 10, Activation::None), vec![pw3]);
        let twice = g.push("twice", Op::Add, vec![pw3, pw3]);
        let dw4 = g.push("dw4", grouped_conv(6, 6, 3, 6, 11, relu), vec![a]);
        let pw4 = g.push("pw4", conv(6, 5, 1, 12, relu), vec![dw4]);
        let head4 = g.push("head4", conv(5, 1, 1, 13, Activation::None), vec![pw4]);
        let dw5 = g.push("dw5", grouped_conv(6, 6, 3, 6, 14, relu), vec![a]);
        let pw5 = g.push("pw5", conv(6, 5, 1, 15, relu), vec![dw5]);
        let head5 = g.push("head5", conv(5, 5, 1, 16, Activation::None), vec![pw5]);
        for out in [head1, head2, head3, twice, head4, pw4, head5] {
            g.output(out);
        }
        for (n, h, w) in [(1, 27, 21), (2, 16, 32)] {
            let xt = Tensor::random([n, 3, h, w], 17, -1.0, 1.0);
            let mut plan = CpuPlan::new(&g, &[xt.shape()]).unwrap();
            assert_eq!(plan.fused_head[head1], Some(pw1));
            assert_eq!(plan.fused_head[head2], Some(pw2));
            assert_eq!(plan.fused_resize[pw2].as_ref().map(|f| f.0), Some(r));
            // pw3 is read twice, pw4 is a graph output, head5 has five outputs.
            let kept = [head3, head4, head5].map(|h| plan.fused_head[h]);
            assert_eq!(kept, [None, None, None]);
            assert!(plan.absorbed[pw1] && plan.absorbed[pw2] && !plan.absorbed[pw5]);
            assert_matches_reference(&mut plan, &[&xt]);
        }
    }

    /// Concat inputs computed straight into their blocks: a conv reading another block of the
    /// same concat, a separable (depthwise → pointwise) conv, a pooled-and-resized branch, a
    /// graph input (copied), a block read again after the concat, a value listed twice and a
    /// concat of a concat (both copied), on odd sizes; at batch 2 nothing is placed and the
    /// result is the same.
    #[test]
    fn concat_blocks_computed_in_place_match_reference() {
        let relu = Activation::Relu;
        let mut g = Graph::new();
        let x = g.input("x", 3);
        let a = g.push("a", conv(3, 5, 3, 1, relu), vec![x]);
        let b = g.push("b", conv(5, 4, 1, 2, Activation::None), vec![a]);
        let p = g.push("p", Op::MaxPool2x2, vec![b]);
        let resize = Op::Resize {
            mode: ResizeMode::Bilinear,
            size: SizeRef::Like(a),
        };
        let r = g.push("r", resize, vec![p]);
        let dw = g.push("dw", grouped_conv(5, 5, 3, 5, 5, relu), vec![a]);
        let pw = g.push("pw", conv(5, 3, 1, 6, relu), vec![dw]);
        let cat1 = g.push("cat1", Op::Concat, vec![a, pw, b, r, x]);
        let d = g.push("d", conv(19, 5, 3, 3, relu), vec![cat1]);
        let e = g.push("e", Op::Add, vec![d, a]);
        let cat2 = g.push("cat2", Op::Concat, vec![e, cat1, e]);
        let out = g.push("out", conv(29, 3, 1, 4, Activation::None), vec![cat2]);
        g.output(out);
        for (n, placed) in [(1, 4), (2, 0)] {
            let xt = Tensor::random([n, 3, 13, 11], 9, -1.0, 1.0);
            let mut plan = CpuPlan::new(&g, &[xt.shape()]).unwrap();
            // a, pw, b, r in cat1 (x is a graph input; cat2's inputs are all copied).
            assert_eq!(plan.fused_depthwise[pw], Some(dw));
            assert_eq!(plan.homes.iter().flatten().count(), placed, "batch {n}");
            assert_matches_reference(&mut plan, &[&xt]);
        }
    }
}
