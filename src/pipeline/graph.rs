//! The stage DAG: edges from `needs` and `@stage` references; cycles are named in full.

use std::collections::{BTreeMap, BTreeSet};

use petgraph::algo::{tarjan_scc, toposort};
use petgraph::graph::{DiGraph, NodeIndex};

use super::config::Pipeline;
use crate::core::diag::{Diagnostic, Diagnostics, Origin};

pub struct Dag {
    graph: DiGraph<String, (Origin, String)>,
    nodes: BTreeMap<String, NodeIndex>,
    /// Stage ids in a deterministic topological order (ties broken by id).
    pub order: Vec<String>,
}

impl Dag {
    pub fn build(p: &Pipeline) -> Result<Dag, Diagnostics> {
        let mut graph = DiGraph::new();
        let mut nodes = BTreeMap::new();
        for id in p.stages.keys() {
            nodes.insert(id.clone(), graph.add_node(id.clone()));
        }
        for def in p.stages.values() {
            let mut seen = BTreeSet::new();
            for dep in def.deps() {
                if let (Some(&from), Some(&to)) = (nodes.get(&dep.stage), nodes.get(&def.id))
                    && seen.insert(dep.stage.clone())
                {
                    graph.add_edge(from, to, (dep.origin, dep.key));
                }
            }
        }
        if toposort(&graph, None).is_err() {
            return Err(Diagnostics(cycle_errors(&graph, p)));
        }
        let order = stable_topo(&graph, &nodes);
        Ok(Dag {
            graph,
            nodes,
            order,
        })
    }

    /// Direct upstream stages of `id`, sorted.
    pub fn parents(&self, id: &str) -> Vec<String> {
        let Some(&n) = self.nodes.get(id) else {
            return Vec::new();
        };
        let mut v: Vec<String> = self
            .graph
            .neighbors_directed(n, petgraph::Direction::Incoming)
            .map(|m| self.graph[m].clone())
            .collect();
        v.sort();
        v
    }

    /// `ids` and everything they depend on.
    pub fn with_ancestors(&self, ids: &[String]) -> BTreeSet<String> {
        let mut out = BTreeSet::new();
        let mut stack: Vec<String> = ids.to_vec();
        while let Some(id) = stack.pop() {
            if out.insert(id.clone()) {
                stack.extend(self.parents(&id));
            }
        }
        out
    }

    pub fn edges(&self) -> Vec<(String, String)> {
        let mut e: Vec<(String, String)> = self
            .graph
            .edge_indices()
            .filter_map(|e| self.graph.edge_endpoints(e))
            .map(|(a, b)| (self.graph[a].clone(), self.graph[b].clone()))
            .collect();
        e.sort();
        e
    }

    pub fn to_dot(&self, name: &str) -> String {
        let mut s = format!("digraph {name:?} {{\n  rankdir=LR;\n  node [shape=box];\n");
        for id in &self.order {
            s.push_str(&format!("  {id:?};\n"));
        }
        for (a, b) in self.edges() {
            s.push_str(&format!("  {a:?} -> {b:?};\n"));
        }
        s.push_str("}\n");
        s
    }
}

/// Kahn's algorithm with a sorted ready set, so the order never depends on hash maps.
fn stable_topo(
    graph: &DiGraph<String, (Origin, String)>,
    nodes: &BTreeMap<String, NodeIndex>,
) -> Vec<String> {
    let mut indeg: BTreeMap<&str, usize> = nodes
        .iter()
        .map(|(id, &n)| {
            (
                id.as_str(),
                graph
                    .neighbors_directed(n, petgraph::Direction::Incoming)
                    .count(),
            )
        })
        .collect();
    let mut ready: BTreeSet<&str> = indeg
        .iter()
        .filter(|(_, d)| **d == 0)
        .map(|(id, _)| *id)
        .collect();
    let mut order = Vec::new();
    while let Some(id) = ready.pop_first() {
        order.push(id.to_string());
        for m in graph.neighbors_directed(nodes[id], petgraph::Direction::Outgoing) {
            let child = graph[m].as_str();
            if let Some(d) = indeg.get_mut(child) {
                *d -= 1;
                if *d == 0 {
                    ready.insert(child);
                }
            }
        }
    }
    order
}

fn cycle_errors(graph: &DiGraph<String, (Origin, String)>, p: &Pipeline) -> Vec<Diagnostic> {
    let mut errors = Vec::new();
    for scc in tarjan_scc(graph) {
        let self_loop = scc.len() == 1 && graph.contains_edge(scc[0], scc[0]);
        if scc.len() < 2 && !self_loop {
            continue;
        }
        let members: BTreeSet<NodeIndex> = scc.iter().copied().collect();
        // Start from the smallest id so the message is stable, then walk inside the SCC.
        let start = *members
            .iter()
            .min_by_key(|n| graph[**n].clone())
            .unwrap_or(&scc[0]);
        let path = cycle_path(graph, start, &members);
        let names: Vec<&str> = path.iter().map(|n| graph[*n].as_str()).collect();
        // Point at the reference that closes the cycle.
        let (last, first) = (path[path.len() - 2], path[path.len() - 1]);
        let (origin, key) = graph
            .find_edge(last, first)
            .map(|e| graph[e].clone())
            .unwrap_or((
                Origin {
                    source: 0,
                    span: 0..0,
                },
                format!("stages.{}", graph[first]),
            ));
        errors.push(Diagnostic::at(
            &p.sources,
            &origin,
            &key,
            format!("dependency cycle: {}", names.join(" -> ")),
        ));
    }
    errors
}

/// A path start -> ... -> start through `members` (depth-first, smallest ids first).
fn cycle_path(
    graph: &DiGraph<String, (Origin, String)>,
    start: NodeIndex,
    members: &BTreeSet<NodeIndex>,
) -> Vec<NodeIndex> {
    fn dfs(
        graph: &DiGraph<String, (Origin, String)>,
        at: NodeIndex,
        start: NodeIndex,
        members: &BTreeSet<NodeIndex>,
        path: &mut Vec<NodeIndex>,
        seen: &mut BTreeSet<NodeIndex>,
    ) -> bool {
        let mut next: Vec<NodeIndex> = graph
            .neighbors_directed(at, petgraph::Direction::Outgoing)
            .filter(|n| members.contains(n))
            .collect();
        next.sort_by_key(|n| graph[*n].clone());
        next.dedup();
        for n in next {
            if n == start {
                path.push(n);
                return true;
            }
            if seen.insert(n) {
                path.push(n);
                if dfs(graph, n, start, members, path, seen) {
                    return true;
                }
                path.pop();
            }
        }
        false
    }
    let mut path = vec![start];
    let mut seen = BTreeSet::from([start]);
    dfs(graph, start, start, members, &mut path, &mut seen);
    path
}
