//! `~/get_type_description` (`type_description_interfaces/srv/GetTypeDescription`), the service
//! by which a ROS 2 node (rclcpp and rclpy since Iron) tells a tool the description and sources
//! of the types its endpoints use, so that a tool without gbar's `.msg` files can decode
//! `/gbar/estimate`. Answered from [`TypeLibrary::with_standard_interfaces`]: gbar's four types,
//! `/rosout`'s Log and the types of the endpoints every node has; a request for another type, or
//! with another hash, is answered unsuccessful with the reason.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use ros2_client::{Name, Node, QosProfile, ServiceMapping, ServiceTypeName};
use serde::{Deserialize, Serialize};

use gbar_live::type_hash::{self, TypeLibrary};

/// The request (field order is the CDR order).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Request {
    pub type_name: String,
    pub type_hash: String,
    pub include_type_sources: bool,
}
impl ros2_client::Message for Request {}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FieldType {
    pub type_id: u8,
    pub capacity: u64,
    pub string_capacity: u64,
    pub nested_type_name: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Field {
    pub name: String,
    pub field_type: FieldType,
    pub default_value: String,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct IndividualTypeDescription {
    pub type_name: String,
    pub fields: Vec<Field>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct TypeDescription {
    pub type_description: IndividualTypeDescription,
    pub referenced_type_descriptions: Vec<IndividualTypeDescription>,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct TypeSource {
    pub type_name: String,
    pub encoding: String,
    pub raw_file_contents: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// The response.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Response {
    pub successful: bool,
    pub failure_reason: String,
    pub type_description: TypeDescription,
    pub type_sources: Vec<TypeSource>,
    pub extra_information: Vec<KeyValue>,
}
impl ros2_client::Message for Response {}

fn individual(d: &type_hash::IndividualTypeDescription) -> IndividualTypeDescription {
    IndividualTypeDescription {
        type_name: d.type_name.clone(),
        fields: d
            .fields
            .iter()
            .map(|f| Field {
                name: f.name.clone(),
                field_type: FieldType {
                    type_id: f.field_type.type_id,
                    capacity: f.field_type.capacity,
                    string_capacity: f.field_type.string_capacity,
                    nested_type_name: f.field_type.nested_type_name.clone(),
                },
                default_value: f.default_value.clone(),
            })
            .collect(),
    }
}

/// The answer to `request`, as rcl's type description service gives it.
pub fn answer(lib: &TypeLibrary, request: &Request) -> Response {
    let failure = |reason: String| Response {
        failure_reason: reason,
        ..Response::default()
    };
    let Ok((top, referenced)) = lib.description(&request.type_name) else {
        return failure(format!(
            "type {} is not used by this node (it describes gbar_msgs' types and the standard types of its endpoints)",
            request.type_name
        ));
    };
    let hash = lib
        .type_hash(&request.type_name)
        .expect("a type with a description has a hash");
    if !request.type_hash.is_empty() && request.type_hash != hash {
        return failure(format!(
            "type {} has hash {hash} on this node, not {}",
            request.type_name, request.type_hash
        ));
    }
    let type_sources = if request.include_type_sources {
        std::iter::once(top)
            .chain(referenced.iter().copied())
            .filter_map(|d| {
                lib.source(&d.type_name).map(|text| TypeSource {
                    type_name: d.type_name.clone(),
                    encoding: "msg".into(),
                    raw_file_contents: text.to_string(),
                })
            })
            .collect()
    } else {
        Vec::new()
    };
    Response {
        successful: true,
        failure_reason: String::new(),
        type_description: TypeDescription {
            type_description: individual(top),
            referenced_type_descriptions: referenced.into_iter().map(individual).collect(),
        },
        type_sources,
        extra_information: Vec::new(),
    }
}

/// Serves `~/get_type_description` of `node` (fully qualified name `fqn`) on a thread of its own
/// until `stop` is set.
pub fn serve(node: &mut Node, fqn: &str, stop: Arc<AtomicBool>) -> Result<(), String> {
    // rcl's services: reliable, volatile, keep last 10.
    let qos = QosProfile::publisher_default().history(ros2_client::qos::History::KeepLast { depth: 10 });
    let name = Name::new(fqn, "get_type_description").map_err(|e| format!("{e:?}"))?;
    let server = node
        .create_server::<Request, Response>(
            ServiceMapping::Enhanced,
            &name,
            &ServiceTypeName::new("type_description_interfaces", "GetTypeDescription"),
            qos.clone(),
            qos,
        )
        .map_err(|e| format!("{e:?}"))?;
    std::thread::Builder::new()
        .name("gbar-type-description".into())
        .spawn(move || {
            let lib = TypeLibrary::with_standard_interfaces();
            while !stop.load(Ordering::Relaxed) {
                match server.receive_request() {
                    Ok(Some((id, request))) => {
                        let _ = server.send_response(id, answer(&lib, &request));
                    }
                    _ => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        })
        .map_err(|e| e.to_string())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use gbar_live::msg::{GravityEstimate, RosMessage};

    #[test]
    fn the_description_of_a_type_hashes_to_its_hash_and_a_wrong_name_or_hash_is_refused() {
        let lib = TypeLibrary::with_standard_interfaces();
        let name = GravityEstimate::ros_type_name();
        let ask = |type_name: &str, type_hash: &str| {
            answer(
                &lib,
                &Request {
                    type_name: type_name.into(),
                    type_hash: type_hash.into(),
                    include_type_sources: true,
                },
            )
        };
        let r = ask(&name, &GravityEstimate::type_hash());
        assert!(r.successful, "{r:?}");
        assert_eq!(r.type_description.type_description.type_name, name);
        let referenced: Vec<&str> = r
            .type_description
            .referenced_type_descriptions
            .iter()
            .map(|d| d.type_name.as_str())
            .collect();
        assert_eq!(referenced, ["builtin_interfaces/msg/Time"]);
        assert_eq!(
            r.type_sources[0].raw_file_contents,
            gbar_live::msg::GRAVITY_ESTIMATE_MSG
        );
        assert!(ask(&name, "").successful, "an empty hash asks for any version");
        let wrong = ask(&name, "RIHS01_00");
        assert!(
            !wrong.successful && wrong.failure_reason.contains("has hash RIHS01_"),
            "{wrong:?}"
        );
        let unknown = ask("std_msgs/msg/String", "");
        assert!(!unknown.successful && unknown.failure_reason.contains("not used by this node"));
    }
}
