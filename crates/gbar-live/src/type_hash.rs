//! ROS 2 type descriptions and their REP-2011 type hashes (`RIHS01_<sha256>`), computed from the
//! `.msg` files as `rosidl_generator_type_description` computes them.
//!
//! Since Iron every ROS 2 endpoint announces its type's hash (`typehash=RIHS01_…;` in the DDS
//! USER_DATA), rosbag2 records it (`type_description_hash`, MCAP `topic_type_hash`), and tools
//! compare it to tell two versions of a type apart. The hash is the SHA-256 of a canonical JSON
//! form of the type's description:
//!
//! ```text
//! {"type_description": {"type_name": "pkg/msg/T", "fields": [{"name": "x", "type":
//!   {"type_id": 11, "capacity": 0, "string_capacity": 0, "nested_type_name": ""}}, …]},
//!  "referenced_type_descriptions": [ every nested type, transitively, sorted by name ]}
//! ```
//!
//! with Python's `json.dumps` separators `", "` and `": "`, keys in that order, constants and
//! comments left out, and default values dropped. The field type ids are those of
//! `type_description_interfaces/msg/FieldType` (a sequence adds 48, 96 or 144 to its element's
//! id for a fixed array, a bounded and an unbounded sequence). The algorithm is checked against
//! the published hashes of standard interfaces (`builtin_interfaces/msg/Time`,
//! `std_msgs/msg/Header`, `rcl_interfaces/msg/Log`, `std_msgs/msg/Float64MultiArray`, …) in the
//! tests below.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use crate::msg::RosMessage as _;

/// The prefix of a version-1 hash string.
pub const RIHS01_PREFIX: &str = "RIHS01_";

/// `builtin_interfaces/msg/Time`, the only type from another package that `gbar_msgs` uses:
/// its fields as its `.msg` file declares them.
pub const BUILTIN_INTERFACES_TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";

/// `rcl_interfaces/msg/Log`, the type of `/rosout`: its fields as its `.msg` file declares them
/// (the level constants are not part of the hash).
pub const RCL_INTERFACES_LOG_MSG: &str = "builtin_interfaces/Time stamp\nuint8 level\nstring name\n\
                                          string msg\nstring file\nstring function\nuint32 line\n";

/// The other interfaces of the endpoints every ros2-client node has (Jazzy's `.msg` and `.srv`
/// field lines, constants and defaults left out as the hash leaves them out): `/parameter_events`,
/// `/clock`, `ros_discovery_info` and the six parameter services.
pub const STANDARD_MSGS: &[(&str, &str)] = &[
    (
        "rcl_interfaces/msg/ParameterEvent",
        "builtin_interfaces/Time stamp\nstring node\nParameter[] new_parameters\nParameter[] changed_parameters\n\
         Parameter[] deleted_parameters\n",
    ),
    ("rcl_interfaces/msg/Parameter", "string name\nParameterValue value\n"),
    (
        "rcl_interfaces/msg/ParameterValue",
        "uint8 type\nbool bool_value\nint64 integer_value\nfloat64 double_value\nstring string_value\n\
         byte[] byte_array_value\nbool[] bool_array_value\nint64[] integer_array_value\n\
         float64[] double_array_value\nstring[] string_array_value\n",
    ),
    (
        "rcl_interfaces/msg/ParameterDescriptor",
        "string name\nuint8 type\nstring description\nstring additional_constraints\nbool read_only false\n\
         bool dynamic_typing false\nFloatingPointRange[<=1] floating_point_range\nIntegerRange[<=1] integer_range\n",
    ),
    (
        "rcl_interfaces/msg/FloatingPointRange",
        "float64 from_value\nfloat64 to_value\nfloat64 step\n",
    ),
    (
        "rcl_interfaces/msg/IntegerRange",
        "int64 from_value\nint64 to_value\nuint64 step\n",
    ),
    (
        "rcl_interfaces/msg/ListParametersResult",
        "string[] names\nstring[] prefixes\n",
    ),
    (
        "rcl_interfaces/msg/SetParametersResult",
        "bool successful\nstring reason\n",
    ),
    ("rosgraph_msgs/msg/Clock", "builtin_interfaces/Time clock\n"),
    (
        "service_msgs/msg/ServiceEventInfo",
        "uint8 event_type\nbuiltin_interfaces/Time stamp\nchar[16] client_gid\nint64 sequence_number\n",
    ),
    ("rmw_dds_common/msg/Gid", "char[16] data\n"),
    (
        "rmw_dds_common/msg/NodeEntitiesInfo",
        "string<=256 node_namespace\nstring<=256 node_name\nGid[] reader_gid_seq\nGid[] writer_gid_seq\n",
    ),
    (
        "rmw_dds_common/msg/ParticipantEntitiesInfo",
        "Gid gid\nNodeEntitiesInfo[] node_entities_info_seq\n",
    ),
    (
        "type_description_interfaces/msg/FieldType",
        "uint8 type_id 0\nuint64 capacity\nuint64 string_capacity\nstring<=255 nested_type_name\n",
    ),
    (
        "type_description_interfaces/msg/Field",
        "string name\nFieldType type\nstring default_value\n",
    ),
    (
        "type_description_interfaces/msg/IndividualTypeDescription",
        "string<=255 type_name\nField[] fields\n",
    ),
    (
        "type_description_interfaces/msg/TypeDescription",
        "IndividualTypeDescription type_description\nIndividualTypeDescription[] referenced_type_descriptions\n",
    ),
    (
        "type_description_interfaces/msg/TypeSource",
        "string type_name\nstring encoding\nstring raw_file_contents\n",
    ),
    ("type_description_interfaces/msg/KeyValue", "string key\nstring value\n"),
];

/// The parameter services of every node: (`pkg/srv/Name`, request fields, response fields).
pub const STANDARD_SRVS: &[(&str, &str, &str)] = &[
    (
        "rcl_interfaces/srv/DescribeParameters",
        "string[] names\n",
        "ParameterDescriptor[] descriptors\n",
    ),
    (
        "rcl_interfaces/srv/GetParameterTypes",
        "string[] names\n",
        "uint8[] types\n",
    ),
    (
        "rcl_interfaces/srv/GetParameters",
        "string[] names\n",
        "ParameterValue[] values\n",
    ),
    (
        "rcl_interfaces/srv/ListParameters",
        "uint64 DEPTH_RECURSIVE=0\nstring[] prefixes\nuint64 depth\n",
        "ListParametersResult result\n",
    ),
    (
        "rcl_interfaces/srv/SetParameters",
        "Parameter[] parameters\n",
        "SetParametersResult[] results\n",
    ),
    (
        "rcl_interfaces/srv/SetParametersAtomically",
        "Parameter[] parameters\n",
        "SetParametersResult result\n",
    ),
    (
        "type_description_interfaces/srv/GetTypeDescription",
        "string type_name\nstring type_hash\nbool include_type_sources true\n",
        "bool successful\nstring failure_reason\nTypeDescription type_description\nTypeSource[] type_sources\n\
         KeyValue[] extra_information\n",
    ),
];

/// The type of one field (`type_description_interfaces/msg/FieldType`, without default value).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldType {
    pub type_id: u8,
    /// The length of a fixed array or the bound of a bounded sequence, else 0.
    pub capacity: u64,
    /// The bound of a bounded string (of the element, for a sequence of strings), else 0.
    pub string_capacity: u64,
    /// `pkg/msg/Type` of a nested type, else empty.
    pub nested_type_name: String,
}

/// One field: its name and type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub name: String,
    pub field_type: FieldType,
    /// The default value as the `.msg` writes it (empty if none): in the description a node
    /// serves (`~/get_type_description`), not in the hash.
    pub default_value: String,
}

/// The description of one type, without the types it references
/// (`type_description_interfaces/msg/IndividualTypeDescription`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IndividualTypeDescription {
    /// `pkg/msg/Type`.
    pub type_name: String,
    pub fields: Vec<Field>,
}

/// A `.msg` line that is neither a field, a constant, a comment nor blank.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{type_name}, line {line}: {reason}")]
pub struct MsgError {
    pub type_name: String,
    pub line: usize,
    pub reason: String,
}

/// The id of a primitive `.msg` type (`FieldType.msg`), as rosidl maps `.msg` to IDL: `byte` is
/// an octet, `char` a uint8.
fn primitive_type_id(name: &str) -> Option<u8> {
    Some(match name {
        "int8" => 2,
        "uint8" | "char" => 3,
        "int16" => 4,
        "uint16" => 5,
        "int32" => 6,
        "uint32" => 7,
        "int64" => 8,
        "uint64" => 9,
        "float32" => 10,
        "float64" => 11,
        "bool" => 15,
        "byte" => 16,
        "string" => 17,
        "wstring" => 18,
        _ => return None,
    })
}

/// The nested type id (`FIELD_TYPE_NESTED_TYPE`).
const NESTED_TYPE: u8 = 1;
/// Added to an element's id for a fixed array, a bounded and an unbounded sequence.
const FIXED_ARRAY: u8 = 48;
const BOUNDED_SEQUENCE: u8 = 96;
const UNBOUNDED_SEQUENCE: u8 = 144;
/// The ids of bounded strings (`string<=N`, `wstring<=N`).
const BOUNDED_STRING: u8 = 21;
const BOUNDED_WSTRING: u8 = 22;

/// Parse the `.msg` text of `type_name` (`pkg/msg/Type`) into its description: one field per
/// field line, in order; constants, comments and default values are left out.
pub fn parse_msg(type_name: &str, text: &str) -> Result<IndividualTypeDescription, MsgError> {
    let package = type_name.split('/').next().unwrap_or_default();
    let bad = |line: usize, reason: String| MsgError {
        type_name: type_name.to_string(),
        line,
        reason,
    };
    let mut fields = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or_default().trim();
        if line.is_empty() {
            continue;
        }
        let (ty, rest) = line
            .split_once(char::is_whitespace)
            .ok_or_else(|| bad(i + 1, format!("`{line}` has a type but no name")))?;
        let rest = rest.trim();
        // A constant is `TYPE NAME=VALUE`: an `=` right after the name (`string<=N` has one in
        // the type, and a default value may hold one).
        let name_end = rest
            .find(|c: char| !(c.is_ascii_alphanumeric() || c == '_'))
            .unwrap_or(rest.len());
        if rest[name_end..].trim_start().starts_with('=') {
            continue;
        }
        let name = rest[..name_end].to_string();
        if name.is_empty() {
            return Err(bad(i + 1, format!("`{rest}` is not a field name")));
        }
        let field_type = parse_field_type(package, ty).map_err(|reason| bad(i + 1, reason))?;
        let default_value = rest[name_end..].trim().to_string();
        fields.push(Field {
            name,
            field_type,
            default_value,
        });
    }
    if fields.is_empty() {
        // rosidl gives an empty message one placeholder member.
        fields.push(Field {
            default_value: String::new(),
            name: "structure_needs_at_least_one_member".to_string(),
            field_type: FieldType {
                type_id: 3,
                capacity: 0,
                string_capacity: 0,
                nested_type_name: String::new(),
            },
        });
    }
    Ok(IndividualTypeDescription {
        type_name: type_name.to_string(),
        fields,
    })
}

/// The type of a field from its `.msg` spelling: `float64`, `string<=8`, `pkg/Type[]`,
/// `Type[4]`, `uint8[<=16]`, …
fn parse_field_type(package: &str, spelled: &str) -> Result<FieldType, String> {
    let (element, array) = match spelled.find('[') {
        Some(i) if spelled.ends_with(']') => (&spelled[..i], Some(&spelled[i + 1..spelled.len() - 1])),
        Some(_) => return Err(format!("`{spelled}` has an unclosed `[`")),
        None => (spelled, None),
    };
    let number = |s: &str| {
        s.parse::<u64>()
            .map_err(|_| format!("`{s}` in `{spelled}` is not a size"))
    };
    let (mut type_id, string_capacity, nested_type_name) = if let Some((base, bound)) = element.split_once("<=") {
        match base {
            "string" => (BOUNDED_STRING, number(bound)?, String::new()),
            "wstring" => (BOUNDED_WSTRING, number(bound)?, String::new()),
            _ => return Err(format!("only strings take a bound, not `{element}`")),
        }
    } else if let Some(id) = primitive_type_id(element) {
        (id, 0, String::new())
    } else {
        let nested = match element.split_once('/') {
            Some((pkg, name)) => format!("{pkg}/msg/{name}"),
            // `Header` alone is std_msgs' (a ROS 1 habit rosidl keeps).
            None if element == "Header" => "std_msgs/msg/Header".to_string(),
            None => format!("{package}/msg/{element}"),
        };
        let valid = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !nested.split('/').all(valid) {
            return Err(format!("`{element}` is not a type"));
        }
        (NESTED_TYPE, 0, nested)
    };
    let mut capacity = 0;
    match array {
        None => {}
        Some("") => type_id += UNBOUNDED_SEQUENCE,
        Some(b) if b.starts_with("<=") => {
            type_id += BOUNDED_SEQUENCE;
            capacity = number(&b[2..])?;
        }
        Some(n) => {
            type_id += FIXED_ARRAY;
            capacity = number(n)?;
        }
    }
    Ok(FieldType {
        type_id,
        capacity,
        string_capacity,
        nested_type_name,
    })
}

/// Type descriptions by name, from which full descriptions and hashes are formed.
#[derive(Debug, Clone, Default)]
pub struct TypeLibrary {
    types: BTreeMap<String, IndividualTypeDescription>,
    /// The `.msg` text each message type was added from (its source, as a node serves it).
    sources: BTreeMap<String, String>,
}

impl TypeLibrary {
    /// A library with `builtin_interfaces/msg/Time`, `rcl_interfaces/msg/Log` and the four
    /// `gbar_msgs` types (from the embedded `.msg` files).
    pub fn gbar() -> TypeLibrary {
        let mut lib = TypeLibrary::default();
        let builtin = [
            ("builtin_interfaces/msg/Time", BUILTIN_INTERFACES_TIME_MSG),
            ("rcl_interfaces/msg/Log", RCL_INTERFACES_LOG_MSG),
        ];
        let ours = [
            (crate::msg::AnnihilationEvent::NAME, crate::msg::ANNIHILATION_EVENT_MSG),
            (crate::msg::GravityEstimate::NAME, crate::msg::GRAVITY_ESTIMATE_MSG),
            (crate::msg::Likelihood::NAME, crate::msg::LIKELIHOOD_MSG),
            (crate::msg::RunInfo::NAME, crate::msg::RUN_INFO_MSG),
        ];
        for (name, text) in builtin {
            lib.add_msg(name, text)
                .expect("the embedded standard definitions parse");
        }
        for (name, text) in ours {
            lib.add_msg(&format!("{}/msg/{name}", crate::msg::PACKAGE), text)
                .expect("the gbar_msgs .msg files parse (tests/gbar/msg.rs checks them)");
        }
        lib
    }

    /// [`TypeLibrary::gbar`] with [`STANDARD_MSGS`] and [`STANDARD_SRVS`].
    pub fn with_standard_interfaces() -> TypeLibrary {
        let mut lib = TypeLibrary::gbar();
        for (name, text) in STANDARD_MSGS {
            lib.add_msg(name, text)
                .expect("the embedded standard definitions parse");
        }
        for (name, request, response) in STANDARD_SRVS {
            lib.add_srv(name, request, response)
                .expect("the embedded standard definitions parse");
        }
        lib
    }

    /// Add the service `srv` (`pkg/srv/Name`) of the `.srv` file's two halves, as rosidl
    /// describes a service: `Name_Request`, `Name_Response`, `Name_Event` (its
    /// `service_msgs/msg/ServiceEventInfo` and at most one request and one response) and `Name`
    /// itself (`request_message`, `response_message`, `event_message`). The hash of `Name` is
    /// the one its request and reply endpoints announce.
    pub fn add_srv(&mut self, srv: &str, request: &str, response: &str) -> Result<(), MsgError> {
        let nested = |name: String, type_id: u8, capacity: u64| FieldType {
            type_id,
            capacity,
            string_capacity: 0,
            nested_type_name: name,
        };
        let field = |name: &str, field_type: FieldType| Field {
            name: name.to_string(),
            field_type,
            default_value: String::new(),
        };
        let (req, resp, event) = (
            format!("{srv}_Request"),
            format!("{srv}_Response"),
            format!("{srv}_Event"),
        );
        self.add_msg(&req, request)?;
        self.add_msg(&resp, response)?;
        let at_most_one = NESTED_TYPE + BOUNDED_SEQUENCE;
        for d in [
            IndividualTypeDescription {
                type_name: event.clone(),
                fields: vec![
                    field(
                        "info",
                        nested("service_msgs/msg/ServiceEventInfo".into(), NESTED_TYPE, 0),
                    ),
                    field("request", nested(req.clone(), at_most_one, 1)),
                    field("response", nested(resp.clone(), at_most_one, 1)),
                ],
            },
            IndividualTypeDescription {
                type_name: srv.to_string(),
                fields: vec![
                    field("request_message", nested(req, NESTED_TYPE, 0)),
                    field("response_message", nested(resp, NESTED_TYPE, 0)),
                    field("event_message", nested(event, NESTED_TYPE, 0)),
                ],
            },
        ] {
            self.types.insert(d.type_name.clone(), d);
        }
        Ok(())
    }

    /// Add the type `type_name` (`pkg/msg/Type`) defined by the `.msg` text.
    pub fn add_msg(&mut self, type_name: &str, text: &str) -> Result<(), MsgError> {
        let d = parse_msg(type_name, text)?;
        self.types.insert(d.type_name.clone(), d);
        self.sources.insert(type_name.to_string(), text.to_string());
        Ok(())
    }

    /// The canonical JSON that the hash of `type_name` is taken of. `Err` names a referenced
    /// type the library does not have.
    pub fn hashable_json(&self, type_name: &str) -> Result<String, String> {
        let (top, referenced) = self.description(type_name)?;
        let mut json = String::from("{\"type_description\": ");
        write_individual(&mut json, top);
        json.push_str(", \"referenced_type_descriptions\": [");
        for (i, d) in referenced.iter().enumerate() {
            if i > 0 {
                json.push_str(", ");
            }
            write_individual(&mut json, d);
        }
        json.push_str("]}");
        Ok(json)
    }

    /// The full description of `type_name` (`type_description_interfaces/msg/TypeDescription`):
    /// the type, and every type it references, transitively, sorted by name as rosidl sorts
    /// them. `Err` names a type the library does not have.
    pub fn description(
        &self,
        type_name: &str,
    ) -> Result<(&IndividualTypeDescription, Vec<&IndividualTypeDescription>), String> {
        let top = self
            .types
            .get(type_name)
            .ok_or_else(|| format!("type {type_name} is not known"))?;
        // A BTreeSet is the sorted order rosidl uses.
        let mut referenced = BTreeSet::new();
        let mut queue: Vec<&str> = nested_names(top).collect();
        while let Some(name) = queue.pop() {
            if referenced.insert(name.to_string()) {
                let d = self
                    .types
                    .get(name)
                    .ok_or_else(|| format!("type {name} (referenced by {type_name}) is not known"))?;
                queue.extend(nested_names(d));
            }
        }
        Ok((top, referenced.iter().map(|n| &self.types[n]).collect()))
    }

    /// The `.msg` text a message type was added from.
    pub fn source(&self, type_name: &str) -> Option<&str> {
        self.sources.get(type_name).map(String::as_str)
    }

    /// The REP-2011 hash of `type_name`: `RIHS01_` and 64 lower-case hex digits.
    pub fn type_hash(&self, type_name: &str) -> Result<String, String> {
        use sha2::Digest;
        let digest = sha2::Sha256::digest(self.hashable_json(type_name)?.as_bytes());
        let mut s = String::from(RIHS01_PREFIX);
        for b in digest {
            let _ = write!(s, "{b:02x}");
        }
        Ok(s)
    }
}

fn nested_names(d: &IndividualTypeDescription) -> impl Iterator<Item = &str> {
    d.fields
        .iter()
        .map(|f| f.field_type.nested_type_name.as_str())
        .filter(|n| !n.is_empty())
}

/// A JSON string as Python's `json.dumps(ensure_ascii=True)` writes it.
fn write_json_string(out: &mut String, s: &str) {
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\r' => out.push_str("\\r"),
            '\t' => out.push_str("\\t"),
            c if (c as u32) < 0x20 || !c.is_ascii() => {
                let mut buf = [0u16; 2];
                for unit in c.encode_utf16(&mut buf) {
                    let _ = write!(out, "\\u{unit:04x}");
                }
            }
            c => out.push(c),
        }
    }
    out.push('"');
}

fn write_individual(out: &mut String, d: &IndividualTypeDescription) {
    out.push_str("{\"type_name\": ");
    write_json_string(out, &d.type_name);
    out.push_str(", \"fields\": [");
    for (i, f) in d.fields.iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        out.push_str("{\"name\": ");
        write_json_string(out, &f.name);
        let t = &f.field_type;
        let _ = write!(
            out,
            ", \"type\": {{\"type_id\": {}, \"capacity\": {}, \"string_capacity\": {}, \"nested_type_name\": ",
            t.type_id, t.capacity, t.string_capacity
        );
        write_json_string(out, &t.nested_type_name);
        out.push_str("}}");
    }
    out.push_str("]}");
}

/// The DDS type names of the endpoints of [`STANDARD_MSGS`]' topic types and of
/// [`STANDARD_SRVS`]' requests and replies, each with the hash it announces (a service's
/// request and reply both announce the service's).
pub fn standard_endpoint_hashes() -> Vec<(String, String)> {
    let lib = TypeLibrary::with_standard_interfaces();
    let dds = |name: &str, suffix: &str| {
        format!(
            "{}{suffix}_",
            name.replace('/', "::")
                .replacen("::msg::", "::msg::dds_::", 1)
                .replacen("::srv::", "::srv::dds_::", 1)
        )
    };
    let hash = |name: &str| lib.type_hash(name).expect("every referenced type is embedded");
    let mut out: Vec<(String, String)> = [
        "rcl_interfaces/msg/ParameterEvent",
        "rosgraph_msgs/msg/Clock",
        "rmw_dds_common/msg/ParticipantEntitiesInfo",
    ]
    .iter()
    .map(|t| (dds(t, ""), hash(t)))
    .collect();
    for (srv, _, _) in STANDARD_SRVS {
        for suffix in ["_Request", "_Response"] {
            out.push((dds(srv, suffix), hash(srv)));
        }
    }
    out
}

/// The DDS USER_DATA a ROS 2 endpoint of a type with hash `hash` announces (`rmw_dds_common`'s
/// encoding): `typehash=RIHS01_…;`.
pub fn user_data_for_hash(hash: &str) -> Vec<u8> {
    format!("typehash={hash};").into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Published hashes of standard interfaces (Jazzy; the `*__description.c` files that
    /// rosidl generates, which rcl and the rmw implementations announce).
    const TIME: &str = "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197";
    const HEADER: &str = "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01";
    const POINT: &str = "RIHS01_6963084842a9b04494d6b2941d11444708d892da2f4b09843b9c43f42a7f6881";
    const LOG: &str = "RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac";
    const MULTI_ARRAY_DIMENSION: &str = "RIHS01_5e773a60a4c7fc8a54985f307c7837aa2994252a126c301957a24e31282c9cbe";
    const MULTI_ARRAY_LAYOUT: &str = "RIHS01_4c66e6f78e740ac103a94cf63259f968e48c617e7699e829b63c21a5cb50dac6";
    const FLOAT64_MULTI_ARRAY: &str = "RIHS01_1025ddc6b9552d191f89ef1a8d2f60f3d373e28b283d8891ddcc974e8c55397f";

    /// The standard types above, from their `.msg` field lines (with the comments, constants
    /// and blank lines a `.msg` file has, which must not change the hash).
    fn standard() -> TypeLibrary {
        let mut lib = TypeLibrary::gbar();
        lib.add_msg(
            "std_msgs/msg/Header",
            "# Standard metadata\n\nbuiltin_interfaces/Time stamp\n\n# frame\nstring frame_id\n",
        )
        .unwrap();
        lib.add_msg(
            "geometry_msgs/msg/Point",
            "# a point\nfloat64 x\nfloat64 y\nfloat64 z\n",
        )
        .unwrap();
        lib.add_msg(
            "std_msgs/msg/MultiArrayDimension",
            "string label   # label of given dimension\nuint32 size    # size\nuint32 stride  # stride\n",
        )
        .unwrap();
        lib.add_msg(
            "std_msgs/msg/MultiArrayLayout",
            "MultiArrayDimension[] dim # Array of dimension properties\nuint32 data_offset        # padding\n",
        )
        .unwrap();
        lib.add_msg(
            "std_msgs/msg/Float64MultiArray",
            "# Please look at the MultiArrayLayout message definition\nMultiArrayLayout  layout        # layout\nfloat64[]         data          # array of data\n",
        )
        .unwrap();
        // Log as its file has it, with the level constants.
        lib.add_msg(
            "rcl_interfaces/msg/Log",
            &format!("uint8 DEBUG=10\nuint8 INFO=20\nuint8 WARN=30\n\n{RCL_INTERFACES_LOG_MSG}"),
        )
        .unwrap();
        lib
    }

    #[test]
    fn the_hashes_of_standard_interfaces_are_the_published_ones() {
        let lib = standard();
        for (name, published) in [
            ("builtin_interfaces/msg/Time", TIME),
            ("std_msgs/msg/Header", HEADER),
            ("geometry_msgs/msg/Point", POINT),
            ("rcl_interfaces/msg/Log", LOG),
            ("std_msgs/msg/MultiArrayDimension", MULTI_ARRAY_DIMENSION),
            ("std_msgs/msg/MultiArrayLayout", MULTI_ARRAY_LAYOUT),
            ("std_msgs/msg/Float64MultiArray", FLOAT64_MULTI_ARRAY),
        ] {
            assert_eq!(lib.type_hash(name).unwrap(), published, "{name}");
        }
        // The embedded Log (without its constants) is the published one too.
        assert_eq!(TypeLibrary::gbar().type_hash("rcl_interfaces/msg/Log").unwrap(), LOG);
    }

    #[test]
    fn the_hashes_of_the_standard_endpoints_every_node_has_are_the_published_ones() {
        // Jazzy's share/<pkg>/<msg|srv>/<Name>.json; the services' are those their request
        // and reply endpoints announce (rmw_zenoh's liveliness tokens carry the same).
        let lib = TypeLibrary::with_standard_interfaces();
        for (name, published) in [
            (
                "rcl_interfaces/msg/ParameterEvent",
                "RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204",
            ),
            (
                "rosgraph_msgs/msg/Clock",
                "RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564",
            ),
            (
                "rcl_interfaces/srv/DescribeParameters",
                "RIHS01_845b484d71eb0673dae682f2e3ba3c4851a65a3dcfb97bddd82c5b57e91e4cff",
            ),
            (
                "rcl_interfaces/srv/GetParameterTypes",
                "RIHS01_da199c878688b3e530bdfe3ca8f74cb9fa0c303101e980a9e8f260e25e1c80ca",
            ),
            (
                "rcl_interfaces/srv/GetParameters",
                "RIHS01_bf9803d5c74cf989a5de3e0c2e99444599a627c7ff75f97b8c05b01003675cbc",
            ),
            (
                "rcl_interfaces/srv/ListParameters",
                "RIHS01_3e6062bfbb27bfb8730d4cef2558221f51a11646d78e7bb30a1e83afac3aad9d",
            ),
            (
                "rcl_interfaces/srv/SetParameters",
                "RIHS01_56eed9a67e169f9cb6c1f987bc88f868c14a8fc9f743a263bc734c154015d7e0",
            ),
            (
                "rcl_interfaces/srv/SetParametersAtomically",
                "RIHS01_0e192ef259c07fc3c07a13191d27002222e65e00ccec653ca05e856f79285fcd",
            ),
            // type_description_interfaces' generated get_type_description__struct.h.
            (
                "type_description_interfaces/srv/GetTypeDescription",
                "RIHS01_69b9c19c1021405984cc60dbbb1edceb147a6538b411d812ba6afabeed962cd5",
            ),
            (
                "type_description_interfaces/srv/GetTypeDescription_Request",
                "RIHS01_470f56ccbcf13d55c78c8b735fb12da03e639e5acded994426c89d94778d9e28",
            ),
            (
                "type_description_interfaces/srv/GetTypeDescription_Response",
                "RIHS01_648c49d976240861a482f961c5621ddd0d2135d8cce6f297a76d4f6376d93b75",
            ),
            (
                "type_description_interfaces/srv/GetTypeDescription_Event",
                "RIHS01_491e3350e7a0b11918fb16a523cf01a22d76fdaa53c43b52164fea14aabb5612",
            ),
        ] {
            assert_eq!(lib.type_hash(name).unwrap(), published, "{name}");
        }
        let announced = standard_endpoint_hashes();
        let of = |t: &str| announced.iter().find(|(n, _)| n == t).map(|(_, h)| h.as_str());
        assert_eq!(
            of("rcl_interfaces::srv::dds_::GetParameters_Request_"),
            of("rcl_interfaces::srv::dds_::GetParameters_Response_")
        );
        assert_eq!(
            of("rcl_interfaces::srv::dds_::GetParameters_Request_"),
            Some("RIHS01_bf9803d5c74cf989a5de3e0c2e99444599a627c7ff75f97b8c05b01003675cbc")
        );
        assert_eq!(
            of("rcl_interfaces::msg::dds_::ParameterEvent_"),
            Some("RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204")
        );
        assert!(of("rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_").is_some());
        assert_eq!(announced.len(), 3 + 2 * STANDARD_SRVS.len());
        // The served description keeps what the hash leaves out.
        let (req, _) = lib
            .description("type_description_interfaces/srv/GetTypeDescription_Request")
            .unwrap();
        assert_eq!(req.fields[2].name, "include_type_sources");
        assert_eq!(req.fields[2].default_value, "true");
    }

    #[test]
    fn field_types_map_as_rosidl_maps_them() {
        let d = parse_msg(
            "p/msg/T",
            "byte a\nchar b\nstring<=8 c\nint32[4] d\nfloat32[<=3] e\nstring<=5[] f\nQ[] g\nwstring h\nbool i 1\nstring J=\"#x\"\nstring k \"a=b\"\nint8 L = 3\n",
        )
        .unwrap();
        let got: Vec<(u8, u64, u64, &str)> = d
            .fields
            .iter()
            .map(|f| {
                let t = &f.field_type;
                (t.type_id, t.capacity, t.string_capacity, t.nested_type_name.as_str())
            })
            .collect();
        assert_eq!(
            got,
            vec![
                (16, 0, 0, ""),
                (3, 0, 0, ""),
                (21, 0, 8, ""),
                (6 + 48, 4, 0, ""),
                (10 + 96, 3, 0, ""),
                (21 + 144, 0, 5, ""),
                (1 + 144, 0, 0, "p/msg/Q"),
                (18, 0, 0, ""),
                (15, 0, 0, ""),
                (17, 0, 0, ""),
            ]
        );
        assert_eq!(
            parse_msg("p/msg/E", "# nothing\nuint8 A=1\n").unwrap().fields[0].name,
            "structure_needs_at_least_one_member"
        );
        let e = parse_msg("p/msg/T", "float64\n").unwrap_err();
        assert_eq!(e.line, 1, "{e}");
        assert!(parse_msg("p/msg/T", "int32<=4 x\n").is_err());
        assert!(parse_msg("p/msg/T", "int32[x] x\n").is_err());
    }

    #[test]
    fn every_gbar_type_has_a_hash_and_a_changed_field_changes_it() {
        let lib = TypeLibrary::gbar();
        let mut seen = BTreeSet::new();
        for name in ["AnnihilationEvent", "GravityEstimate", "Likelihood", "RunInfo"] {
            let h = lib.type_hash(&format!("gbar_msgs/msg/{name}")).unwrap();
            assert!(h.len() == 7 + 64 && h.starts_with(RIHS01_PREFIX), "{h}");
            assert!(seen.insert(h));
        }
        let mut changed = TypeLibrary::gbar();
        changed
            .add_msg(
                "gbar_msgs/msg/Likelihood",
                &crate::msg::LIKELIHOOD_MSG.replace("float64[] likelihood", "float32[] likelihood"),
            )
            .unwrap();
        assert_ne!(
            changed.type_hash("gbar_msgs/msg/Likelihood").unwrap(),
            lib.type_hash("gbar_msgs/msg/Likelihood").unwrap()
        );
        assert!(lib.type_hash("gbar_msgs/msg/Nope").is_err());
        assert_eq!(user_data_for_hash("RIHS01_ab"), b"typehash=RIHS01_ab;".to_vec());
    }
}
