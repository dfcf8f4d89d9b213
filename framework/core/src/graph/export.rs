//! Drawings of a graph: Graphviz dot and Mermaid.

use super::check::Graph;
use super::plan::DEFAULT_MACHINE;

/// Graphviz dot; nodes are grouped by machine when the graph names machines.
pub fn dot(graph: &Graph) -> String {
    let mut out = format!(
        "digraph \"{}\" {{\n  rankdir=LR;\n  node [shape=box, style=rounded];\n",
        graph.name
    );
    let machines = machines(graph);
    for (i, machine) in machines.iter().enumerate() {
        let indent = if machines.len() > 1 {
            out.push_str(&format!(
                "  subgraph cluster_{i} {{\n    label=\"{machine}\";\n"
            ));
            "    "
        } else {
            "  "
        };
        for n in graph
            .nodes
            .iter()
            .filter(|n| machine_of(n) == machine.as_str())
        {
            out.push_str(&format!(
                "{indent}\"{}\" [label=\"{}\\n{}\"];\n",
                n.id, n.id, n.kind
            ));
        }
        if machines.len() > 1 {
            out.push_str("  }\n");
        }
    }
    for n in &graph.nodes {
        for w in &n.inputs {
            out.push_str(&format!(
                "  \"{}\" -> \"{}\" [label=\"{} → {} ({})\"];\n",
                w.from_node, n.id, w.from_port, w.port, w.kind
            ));
        }
    }
    out.push_str("}\n");
    out
}

/// A Mermaid flowchart.
pub fn mermaid(graph: &Graph) -> String {
    let mut out = String::from("flowchart LR\n");
    let machines = machines(graph);
    for machine in &machines {
        if machines.len() > 1 {
            out.push_str(&format!("  subgraph {machine}\n"));
        }
        for n in graph
            .nodes
            .iter()
            .filter(|n| machine_of(n) == machine.as_str())
        {
            out.push_str(&format!("  {}[\"{}<br/>{}\"]\n", n.id, n.id, n.kind));
        }
        if machines.len() > 1 {
            out.push_str("  end\n");
        }
    }
    for n in &graph.nodes {
        for w in &n.inputs {
            out.push_str(&format!(
                "  {} -->|{} → {}| {}\n",
                w.from_node, w.from_port, w.port, n.id
            ));
        }
    }
    out
}

fn machine_of(n: &super::check::CheckedNode) -> &str {
    n.machine.as_deref().unwrap_or(DEFAULT_MACHINE)
}

fn machines(graph: &Graph) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for n in &graph.nodes {
        let m = machine_of(n).to_owned();
        if !names.contains(&m) {
            names.push(m);
        }
    }
    names
}
