//! Node parameters: documentation and validation derived from one serde + schemars struct, so
//! the catalogue, the checker and the node can never disagree.

use schemars::JsonSchema;
use serde::de::DeserializeOwned;
use serde_json::Value as Json;

/// What `segflow nodes KIND` prints for one parameter.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ParamDoc {
    /// Field name as written in the graph file.
    pub name: String,
    /// JSON-schema type, e.g. `number`, `string`, `array of number`, or the choices.
    pub type_name: String,
    /// The field's doc comment.
    pub description: String,
    /// The default, in TOML syntax; `None` when the parameter is required.
    pub default: Option<String>,
    /// Inclusive lower bound.
    pub minimum: Option<f64>,
    /// Inclusive upper bound.
    pub maximum: Option<f64>,
    /// Exclusive lower bound.
    pub exclusive_minimum: Option<f64>,
    /// Exclusive upper bound.
    pub exclusive_maximum: Option<f64>,
    /// Allowed values of an enumeration.
    pub choices: Vec<String>,
    /// Whether the parameter names a file (or folder) the node reads or writes, declared on
    /// the field with `#[schemars(extend("x-segflow-file" = "reads"))]` or `"writes"`.
    pub file: Option<FileUse>,
}

/// What a node does with the file a parameter names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FileUse {
    /// Reads it (a file, or a folder of files).
    Reads,
    /// Writes it.
    Writes,
}

impl ParamDoc {
    /// The allowed range as text, e.g. `> 0`, `[0, 1]`; empty when unbounded.
    pub fn range_text(&self) -> String {
        let lo = self
            .minimum
            .map(|v| (">=", v))
            .or(self.exclusive_minimum.map(|v| (">", v)));
        let hi = self
            .maximum
            .map(|v| ("<=", v))
            .or(self.exclusive_maximum.map(|v| ("<", v)));
        match (lo, hi) {
            (Some((a, x)), Some((b, y))) => format!("{a} {x} and {b} {y}"),
            (Some((a, x)), None) => format!("{a} {x}"),
            (None, Some((b, y))) => format!("{b} {y}"),
            (None, None) => String::new(),
        }
    }

    /// Checks a number against the bounds; the error says what was expected.
    pub fn check_range(&self, v: f64) -> Result<(), String> {
        let ok = self.minimum.is_none_or(|m| v >= m)
            && self.maximum.is_none_or(|m| v <= m)
            && self.exclusive_minimum.is_none_or(|m| v > m)
            && self.exclusive_maximum.is_none_or(|m| v < m);
        if ok {
            Ok(())
        } else {
            Err(format!("a value {}", self.range_text()))
        }
    }
}

/// Why a parameter's value is refused whatever the kind: out of its declared range, or not
/// a finite number.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// What is wrong, to follow "parameter `p`".
    pub problem: String,
    /// What was expected.
    pub expected: String,
}

impl ParamDoc {
    /// Checks `value` against what the schema declares (its range) and what no node can use
    /// (NaN, infinities, anywhere in it): [`crate::graph::check`] and every build of a node
    /// apply this same rule.
    pub fn refuse(&self, value: &toml::Value) -> Option<Refusal> {
        if let Some(bad) = non_finite(value) {
            return Some(Refusal {
                problem: format!("holds {bad}, which is not a number a node can use"),
                expected: "finite numbers (no nan, inf or -inf)".to_owned(),
            });
        }
        let number = value.as_float().or(value.as_integer().map(|i| i as f64));
        match number.map(|v| self.check_range(v)) {
            Some(Err(expected)) => Some(Refusal {
                problem: format!("= {value} is out of range"),
                expected,
            }),
            _ => None,
        }
    }
}

/// The first NaN or infinity in `value`, looked for without recursion (a value can nest
/// deeply).
fn non_finite(value: &toml::Value) -> Option<f64> {
    let mut stack = vec![value];
    while let Some(v) = stack.pop() {
        match v {
            toml::Value::Float(f) if !f.is_finite() => return Some(*f),
            toml::Value::Array(items) => stack.extend(items.iter().rev()),
            toml::Value::Table(table) => stack.extend(table.values().rev()),
            _ => {}
        }
    }
    None
}

/// The parameters of one node kind.
#[derive(Debug, Clone, Default)]
pub struct ParamSchema {
    /// One entry per field, in declaration order.
    pub params: Vec<ParamDoc>,
    /// The parameter struct's JSON Schema, which the docs are read from and which
    /// `segflow schema` puts in the schema of graph files.
    pub json: Json,
}

/// The JSON Schema (draft 2020-12) of `T`, every subschema inlined so that it can be embedded
/// in another schema as it is.
pub fn json_schema_of<T: JsonSchema>() -> Json {
    let generator = schemars::generate::SchemaSettings::draft2020_12()
        .with(|s| s.inline_subschemas = true)
        .into_generator();
    generator.into_root_schema_for::<T>().to_value()
}

impl ParamSchema {
    /// Derives the documentation of a parameter struct from its JSON schema.
    pub fn of<T: JsonSchema>() -> Self {
        let json = json_schema_of::<T>();
        let root = &json;
        let required: Vec<&str> = root
            .get("required")
            .and_then(Json::as_array)
            .map(|a| a.iter().filter_map(Json::as_str).collect())
            .unwrap_or_default();
        let params = root
            .get("properties")
            .and_then(Json::as_object)
            .map(|props| {
                props
                    .iter()
                    .map(|(name, p)| param_doc(name, p, required.contains(&name.as_str())))
                    .collect()
            })
            .unwrap_or_default();
        ParamSchema { params, json }
    }

    /// The documentation of one parameter.
    pub fn get(&self, name: &str) -> Option<&ParamDoc> {
        self.params.iter().find(|p| p.name == name)
    }

    /// Every parameter name.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.params.iter().map(|p| p.name.as_str())
    }
}

fn param_doc(name: &str, p: &Json, required: bool) -> ParamDoc {
    let num = |k: &str| p.get(k).and_then(Json::as_f64);
    let choices = choices_of(p);
    let default = if required {
        None
    } else {
        Some(
            p.get("default")
                .map(json_to_toml_text)
                .unwrap_or_else(|| "none".into()),
        )
    };
    ParamDoc {
        name: name.to_owned(),
        type_name: describe(p),
        description: p
            .get("description")
            .and_then(Json::as_str)
            .unwrap_or("")
            .to_owned(),
        default,
        minimum: num("minimum"),
        maximum: num("maximum"),
        exclusive_minimum: num("exclusiveMinimum"),
        exclusive_maximum: num("exclusiveMaximum"),
        choices,
        file: match p.get("x-segflow-file").and_then(Json::as_str) {
            Some("reads") => Some(FileUse::Reads),
            Some("writes") => Some(FileUse::Writes),
            _ => None,
        },
    }
}

fn choices_of(p: &Json) -> Vec<String> {
    let from_enum = |v: &Json| -> Vec<String> {
        v.get("enum")
            .and_then(Json::as_array)
            .map(|a| {
                a.iter()
                    .filter_map(Json::as_str)
                    .map(str::to_owned)
                    .collect()
            })
            .unwrap_or_default()
    };
    let direct = from_enum(p);
    if !direct.is_empty() {
        return direct;
    }
    // Enums with documented variants come as oneOf [{const: ..}, ..].
    p.get("oneOf")
        .and_then(Json::as_array)
        .map(|alts| {
            alts.iter()
                .flat_map(|a| {
                    a.get("const")
                        .and_then(Json::as_str)
                        .map(|s| vec![s.to_owned()])
                        .unwrap_or_else(|| from_enum(a))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The choices of an enumeration (`"a" | "b"`), or else the type.
fn describe(p: &Json) -> String {
    let choices = choices_of(p);
    if choices.is_empty() {
        return type_name(p);
    }
    choices
        .iter()
        .map(|c| format!("\"{c}\""))
        .collect::<Vec<_>>()
        .join(" | ")
}

fn type_name(p: &Json) -> String {
    match p.get("type") {
        Some(Json::String(t)) if t == "array" => match p.get("items") {
            Some(items) if !choices_of(items).is_empty() => {
                format!("array of ({})", describe(items))
            }
            Some(items) => format!("array of {}", type_name(items)),
            None => "array".into(),
        },
        Some(Json::String(t)) => t.clone(),
        Some(Json::Array(ts)) => ts
            .iter()
            .filter_map(Json::as_str)
            .filter(|t| *t != "null")
            .collect::<Vec<_>>()
            .join(" or "),
        _ => match p.get("anyOf").or(p.get("oneOf")).and_then(Json::as_array) {
            Some(alts) => {
                let mut names: Vec<String> = Vec::new();
                for name in alts.iter().map(describe).filter(|t| t != "null") {
                    if !names.contains(&name) {
                        names.push(name);
                    }
                }
                names.join(" or ")
            }
            None => "value".into(),
        },
    }
}

fn json_to_toml_text(v: &Json) -> String {
    match v {
        Json::Null => "none".into(),
        Json::String(s) => format!("\"{s}\""),
        Json::Array(a) => format!(
            "[{}]",
            a.iter()
                .map(json_to_toml_text)
                .collect::<Vec<_>>()
                .join(", ")
        ),
        Json::Object(o) => format!(
            "{{ {} }}",
            o.iter()
                .map(|(k, v)| format!("{k} = {}", json_to_toml_text(v)))
                .collect::<Vec<_>>()
                .join(", ")
        ),
        other => other.to_string(),
    }
}

/// A parameter that a node's constructor refuses, named so the checker can point at it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}")]
pub struct ParamError {
    /// The parameter (top-level field name), or `None` for the node as a whole.
    pub field: Option<String>,
    /// What is wrong and what was expected.
    pub message: String,
}

impl ParamError {
    /// An error about one parameter.
    pub fn field(field: &str, message: impl Into<String>) -> Self {
        ParamError {
            field: Some(field.to_owned()),
            message: message.into(),
        }
    }

    /// An error about the node as a whole.
    pub fn node(message: impl Into<String>) -> Self {
        ParamError {
            field: None,
            message: message.into(),
        }
    }
}

/// Deserialises a parameter table; a type error names the offending field.
pub fn deserialize<T: DeserializeOwned>(table: toml::Table) -> Result<T, ParamError> {
    serde_path_to_error::deserialize::<_, T>(toml::Value::Table(table)).map_err(|e| {
        let path = e.path().to_string();
        let field = path
            .split(['.', '['])
            .next()
            .filter(|f| !f.is_empty() && *f != "?")
            .map(str::to_owned);
        ParamError {
            field,
            message: e.into_inner().message().to_owned(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Test parameters.
    #[derive(Debug, serde::Deserialize, serde::Serialize, schemars::JsonSchema)]
    #[serde(deny_unknown_fields)]
    struct Example {
        /// Cutoff in Hz.
        #[schemars(range(min = 0.5, max = 100.0))]
        cutoff_hz: f64,
        /// How to pace.
        #[serde(default)]
        pace: Pace,
        /// Names.
        #[serde(default)]
        names: Vec<String>,
    }

    #[derive(Debug, Default, serde::Deserialize, serde::Serialize, schemars::JsonSchema)]
    #[serde(rename_all = "snake_case")]
    enum Pace {
        #[default]
        Fast,
        Recorded,
    }

    #[test]
    fn docs_come_from_the_struct() {
        let s = ParamSchema::of::<Example>();
        assert_eq!(
            s.names().collect::<Vec<_>>(),
            ["cutoff_hz", "pace", "names"]
        );
        let cutoff = s.get("cutoff_hz").unwrap();
        assert_eq!(cutoff.description, "Cutoff in Hz.");
        assert_eq!(cutoff.default, None);
        assert_eq!(cutoff.range_text(), ">= 0.5 and <= 100");
        assert!(cutoff.check_range(0.4).is_err());
        assert!(cutoff.check_range(50.0).is_ok());
        let pace = s.get("pace").unwrap();
        assert_eq!(pace.choices, ["fast", "recorded"]);
        assert_eq!(pace.default.as_deref(), Some("\"fast\""));
        assert_eq!(s.get("names").unwrap().type_name, "array of string");
    }

    #[test]
    fn type_errors_name_the_field() {
        let table: toml::Table = toml::from_str("cutoff_hz = \"fast\"").unwrap();
        let err = deserialize::<Example>(table).unwrap_err();
        assert_eq!(err.field.as_deref(), Some("cutoff_hz"));
        assert!(err.message.contains("expected f64"), "{}", err.message);
    }
}
