//! zenoh access control for an authenticated swarm, generated from who is who.
//!
//! Every member of the swarm holds a TLS certificate of the swarm's authority, and every
//! link is mutual TLS (`[zenoh.tls]`, `enable_mtls`), so each zenoh node knows the common
//! name of the certificate at the other end of each of its links. zenoh's access control
//! (the `access_control` section of its configuration) then decides, per link, what the
//! node accepts from that identity (ingress) and sends to it (egress). [`AccessSettings`]
//! names the identities and their roles; [`AccessSettings::to_acl`] turns them into that
//! section. Every honest node (routers, calibrator hosts, producers, ground tools) carries
//! the same table, so a message is checked by the first honest node it reaches, whichever
//! path gossip gave it.
//!
//! | identity (common name) | may publish (put, token, queryable, reply) | may query |
//! |---|---|---|
//! | a vehicle `V` | everything under `<root>/V/**` (its calibration and status only when no calibrator host calibrates it) | calibrations, statuses |
//! | a calibrator host | calibration, status, geo, alive of the vehicles it calibrates | calibrations, statuses |
//! | a producer (a replay, a downlink hub) | geo and alive of the vehicles it plays | calibrations, statuses |
//! | a ground station | nothing | everything, `point` included |
//! | a router | everything (it forwards what the first hop checked) | everything |
//!
//! Every member may subscribe to, and receive, anything under `<root>/**`. Anything else
//! (an unknown or missing certificate name, a key outside the root) is refused: the
//! default permission is deny.

use std::collections::{BTreeMap, BTreeSet};

use boresight_schemas::VehicleId;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};

use crate::names::{DEFAULT_ROOT, Names, Topic};

/// Who is who in the swarm, by the common name of each member's TLS certificate.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AccessSettings {
    /// The root of the keys protected; `boresight` fills in `[serve] root` when unset.
    pub root: Option<String>,
    /// Vehicles; the common name of each one's certificate is its vehicle id.
    pub vehicles: Vec<String>,
    /// Calibrator hosts that calibrate vehicles other than themselves: common name → the
    /// vehicles whose calibration, status, geo and liveliness it publishes. A vehicle
    /// listed here may no longer publish its own calibration or status.
    pub calibrators: BTreeMap<String, Vec<String>>,
    /// Producers of other vehicles' GNSS (a replay, a simulator, a downlink hub): common
    /// name → the vehicles whose geo and liveliness it publishes.
    pub producers: BTreeMap<String, Vec<String>>,
    /// Ground stations: read everything, and alone may query `point`.
    pub ground_stations: Vec<String>,
    /// Routers: trusted to forward what the first honest hop accepted.
    pub routers: Vec<String>,
    /// Most messages a second a member may put on each key it publishes (a vehicle's
    /// geo, calibration, status and target fix; a host's and a producer's for the
    /// vehicles they publish). Every node carrying the table drops, on arrival, a put
    /// that comes sooner than `1 / max_rate_hz` after the one before it on the same key
    /// and link (zenoh's downsampling, [`AccessSettings::to_downsampling`]), so one
    /// member's flood is cut at the first honest node instead of reaching everyone.
    /// Unset or 0: no limit.
    pub max_rate_hz: Option<f64>,
}

/// Why an access-control table could not be generated.
#[derive(Debug, thiserror::Error)]
pub enum AccessError {
    /// A vehicle id (in `vehicles` or a calibrator's or producer's list) is not one.
    #[error("access control: {role} {name:?}: {source}")]
    BadVehicle {
        /// Where it was listed.
        role: &'static str,
        /// The offending name.
        name: String,
        /// Why it is not a vehicle id.
        #[source]
        source: boresight_schemas::VehicleIdError,
    },
    /// An empty common name, or one with characters zenoh cannot match exactly.
    #[error("access control: {role} common name {name:?} is empty or has '*', '$' or '/'")]
    BadName {
        /// Where it was listed.
        role: &'static str,
        /// The offending name.
        name: String,
    },
    /// Nobody is named: the table would refuse every link.
    #[error("access control: no identity is named ([zenoh.access] is empty)")]
    Empty,
    /// `max_rate_hz` is negative or not a number.
    #[error("access control: max_rate_hz = {0} is not a rate (messages a second, 0 for no limit)")]
    BadRate(f64),
}

/// Every message kind zenoh's access control knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// What publishing means: data, a queryable and its replies, a liveliness token.
const PUBLISH: [&str; 5] = [
    "put",
    "delete",
    "declare_queryable",
    "reply",
    "liveliness_token",
];

/// What listening means (queries are separate: they reach queryables such as `point`).
const LISTEN: [&str; 3] = [
    "declare_subscriber",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// One rule of the table under construction.
struct Rule {
    id: String,
    messages: &'static [&'static str],
    flow: &'static [&'static str],
    keys: Vec<String>,
    permission: &'static str,
}

impl Rule {
    fn to_json(&self) -> Value {
        json!({
            "id": self.id,
            "messages": self.messages,
            "flows": self.flow,
            "key_exprs": self.keys,
            "permission": self.permission,
        })
    }
}

impl AccessSettings {
    /// The `access_control` section of a zenoh configuration (JSON).
    pub fn to_acl(&self) -> Result<Value, AccessError> {
        let names = Names::new(self.root.as_deref().unwrap_or(DEFAULT_ROOT));
        let vehicles = parse_vehicles("vehicle", &self.vehicles)?;
        let mut calibrators = BTreeMap::new();
        for (host, list) in &self.calibrators {
            check_name("calibrator", host)?;
            calibrators.insert(host.as_str(), parse_vehicles("calibrated vehicle", list)?);
        }
        let mut calibrated_elsewhere: BTreeSet<&VehicleId> = BTreeSet::new();
        for (host, list) in &calibrators {
            calibrated_elsewhere.extend(list.iter().filter(|v| v.as_str() != *host));
        }
        let mut producers = BTreeMap::new();
        for (producer, list) in &self.producers {
            check_name("producer", producer)?;
            producers.insert(producer.as_str(), parse_vehicles("produced vehicle", list)?);
        }
        for g in &self.ground_stations {
            check_name("ground station", g)?;
        }
        for r in &self.routers {
            check_name("router", r)?;
        }

        let subtree = names.subtree();
        // The rules every member shares, then one or two of its own per identity.
        let mut rules = vec![
            Rule {
                id: "listen".into(),
                messages: &LISTEN,
                flow: &["ingress"],
                keys: vec![subtree.clone()],
                permission: "allow",
            },
            Rule {
                id: "ask-calibrations".into(),
                messages: &["query"],
                flow: &["ingress"],
                keys: vec![names.all(Topic::Calibration), names.all(Topic::Status)],
                permission: "allow",
            },
            Rule {
                id: "receive".into(),
                messages: &ALL_MESSAGES,
                flow: &["egress"],
                keys: vec![subtree.clone()],
                permission: "allow",
            },
            Rule {
                id: "ask-anything".into(),
                messages: &["query"],
                flow: &["ingress"],
                keys: vec![subtree.clone()],
                permission: "allow",
            },
            Rule {
                id: "route".into(),
                messages: &ALL_MESSAGES,
                flow: &["ingress", "egress"],
                keys: vec!["**".into()],
                permission: "allow",
            },
        ];
        // identity → the ids of its rules.
        let mut policies: BTreeMap<String, Vec<String>> = BTreeMap::new();
        let member = |policies: &mut BTreeMap<String, Vec<String>>, name: &str| {
            policies
                .entry(name.to_string())
                .or_insert_with(|| vec!["listen".into(), "receive".into()]);
        };
        for v in &vehicles {
            member(&mut policies, v.as_str());
            let own = format!("publish-{v}");
            rules.push(Rule {
                id: own.clone(),
                messages: &PUBLISH,
                flow: &["ingress"],
                keys: vec![names.vehicle_subtree(v)],
                permission: "allow",
            });
            let mine = policies.entry(v.to_string()).or_default();
            mine.extend([own, "ask-calibrations".into()]);
            if calibrated_elsewhere.contains(v) {
                // Deny wins over allow in zenoh's decision: the subtree rule above
                // cannot let these through.
                let not_own = format!("not-calibration-{v}");
                rules.push(Rule {
                    id: not_own.clone(),
                    messages: &PUBLISH,
                    flow: &["ingress"],
                    keys: vec![names.calibration(v), names.status(v)],
                    permission: "deny",
                });
                mine.push(not_own);
            }
        }
        for (host, list) in &calibrators {
            member(&mut policies, host);
            let id = format!("calibrate-{host}");
            rules.push(Rule {
                id: id.clone(),
                messages: &PUBLISH,
                flow: &["ingress"],
                keys: list
                    .iter()
                    .flat_map(|v| {
                        [
                            names.calibration(v),
                            names.status(v),
                            names.geo(v),
                            names.alive(v),
                        ]
                    })
                    .collect(),
                permission: "allow",
            });
            let mine = policies.entry(host.to_string()).or_default();
            mine.extend([id, "ask-calibrations".into()]);
        }
        for (producer, list) in &producers {
            member(&mut policies, producer);
            let id = format!("produce-{producer}");
            rules.push(Rule {
                id: id.clone(),
                messages: &["put", "liveliness_token"],
                flow: &["ingress"],
                keys: list
                    .iter()
                    .flat_map(|v| [names.geo(v), names.alive(v)])
                    .collect(),
                permission: "allow",
            });
            let mine = policies.entry(producer.to_string()).or_default();
            mine.extend([id, "ask-calibrations".into()]);
        }
        for g in &self.ground_stations {
            member(&mut policies, g);
            policies
                .entry(g.clone())
                .or_default()
                .push("ask-anything".into());
        }
        for r in &self.routers {
            member(&mut policies, r);
            policies.entry(r.clone()).or_default().push("route".into());
        }
        if policies.is_empty() {
            return Err(AccessError::Empty);
        }
        // Rules no identity uses are left out (zenoh would accept them; they would only
        // be noise in the table an operator reads).
        let used: BTreeSet<&String> = policies.values().flatten().collect();
        let rules: Vec<Value> = rules
            .iter()
            .filter(|r| used.contains(&r.id))
            .map(Rule::to_json)
            .collect();
        let subjects: Vec<Value> = policies
            .keys()
            .map(|name| json!({ "id": name, "cert_common_names": [name] }))
            .collect();
        let policies: Vec<Value> = policies
            .iter()
            .map(|(name, rules)| {
                let mut rules = rules.clone();
                rules.sort();
                rules.dedup();
                json!({ "id": name, "rules": rules, "subjects": [name] })
            })
            .collect();
        Ok(json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }))
    }
}

impl AccessSettings {
    /// The `downsampling` section of a zenoh configuration (JSON) for
    /// [`AccessSettings::max_rate_hz`]: one rule per key some member may put, on ingress.
    /// zenoh keeps each rule's clock per link, so the limit is per member on its own
    /// link, and per key on a router's link to another router (which carries many
    /// members, each on its own keys). `None` without a limit.
    pub fn to_downsampling(&self) -> Result<Option<Value>, AccessError> {
        let rate = match self.max_rate_hz {
            None => return Ok(None),
            Some(r) if !r.is_finite() || r < 0.0 => return Err(AccessError::BadRate(r)),
            Some(0.0) => return Ok(None),
            Some(r) => r,
        };
        let names = Names::new(self.root.as_deref().unwrap_or(DEFAULT_ROOT));
        let mut keys = BTreeSet::new();
        for v in parse_vehicles("vehicle", &self.vehicles)? {
            keys.extend([
                names.geo(&v),
                names.calibration(&v),
                names.status(&v),
                names.target_fix(&v),
            ]);
        }
        for list in self.calibrators.values() {
            for v in parse_vehicles("calibrated vehicle", list)? {
                keys.extend([names.geo(&v), names.calibration(&v), names.status(&v)]);
            }
        }
        for list in self.producers.values() {
            for v in parse_vehicles("produced vehicle", list)? {
                keys.insert(names.geo(&v));
            }
        }
        if keys.is_empty() {
            return Ok(None);
        }
        let rules: Vec<Value> = keys
            .iter()
            .map(|k| json!({ "key_expr": k, "freq": rate }))
            .collect();
        Ok(Some(json!([{
            "id": "per-member-rate",
            "flows": ["ingress"],
            "messages": ["put", "delete"],
            "rules": rules,
        }])))
    }
}

/// What one identity may do under a table, read back from the generated zenoh rules.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Permissions {
    /// The identity's role(s) in the table, in words.
    pub roles: Vec<&'static str>,
    /// Keys it may publish on (put, delete, queryable, reply, liveliness token); with the
    /// kinds allowed where they are fewer than all of those.
    pub publish: Vec<String>,
    /// Keys it may query.
    pub query: Vec<String>,
    /// Keys it may subscribe to.
    pub subscribe: Vec<String>,
    /// Keys denied to it whatever else allows them.
    pub denied: Vec<String>,
}

impl AccessSettings {
    /// What `name` (a certificate's common name) may do, or None when the table does not
    /// name it (then it is refused everything).
    pub fn permissions(&self, name: &str) -> Result<Option<Permissions>, AccessError> {
        let acl = self.to_acl()?;
        let Some(policy) = acl["policies"]
            .as_array()
            .and_then(|p| p.iter().find(|p| p["id"] == name))
        else {
            return Ok(None);
        };
        let ids: Vec<&str> = policy["rules"]
            .as_array()
            .map(|r| r.iter().filter_map(Value::as_str).collect())
            .unwrap_or_default();
        let mut out = Permissions::default();
        let role = |yes: bool, word: &'static str, out: &mut Permissions| {
            if yes {
                out.roles.push(word);
            }
        };
        role(self.vehicles.iter().any(|v| v == name), "vehicle", &mut out);
        role(
            self.calibrators.contains_key(name),
            "calibrator host",
            &mut out,
        );
        role(self.producers.contains_key(name), "producer", &mut out);
        role(
            self.ground_stations.iter().any(|v| v == name),
            "ground station",
            &mut out,
        );
        role(self.routers.iter().any(|v| v == name), "router", &mut out);
        for rule in acl["rules"].as_array().into_iter().flatten() {
            if !rule["id"].as_str().is_some_and(|id| ids.contains(&id))
                || !rule["flows"]
                    .as_array()
                    .is_some_and(|f| f.contains(&json!("ingress")))
            {
                continue;
            }
            let messages: Vec<&str> = rule["messages"]
                .as_array()
                .map(|m| m.iter().filter_map(Value::as_str).collect())
                .unwrap_or_default();
            let keys: Vec<String> = rule["key_exprs"]
                .as_array()
                .map(|k| {
                    k.iter()
                        .filter_map(Value::as_str)
                        .map(str::to_string)
                        .collect()
                })
                .unwrap_or_default();
            if rule["permission"] == "deny" {
                out.denied.extend(keys);
                continue;
            }
            let publishes: Vec<&str> = PUBLISH
                .iter()
                .copied()
                .filter(|m| messages.contains(m))
                .collect();
            if !publishes.is_empty() {
                let suffix = if publishes.len() == PUBLISH.len() {
                    String::new()
                } else {
                    format!(" ({})", publishes.join(", "))
                };
                out.publish
                    .extend(keys.iter().map(|k| format!("{k}{suffix}")));
            }
            if messages.contains(&"query") {
                out.query.extend(keys.iter().cloned());
            }
            if messages.contains(&"declare_subscriber") {
                out.subscribe.extend(keys.iter().cloned());
            }
        }
        Ok(Some(out))
    }
}

fn parse_vehicles(role: &'static str, list: &[String]) -> Result<Vec<VehicleId>, AccessError> {
    list.iter()
        .map(|name| {
            VehicleId::new(name.as_str()).map_err(|source| AccessError::BadVehicle {
                role,
                name: name.clone(),
                source,
            })
        })
        .collect()
}

fn check_name(role: &'static str, name: &str) -> Result<(), AccessError> {
    if name.is_empty() || name.contains(['*', '$', '/']) {
        return Err(AccessError::BadName {
            role,
            name: name.to_string(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn swarm() -> AccessSettings {
        AccessSettings {
            root: Some("bs/t".into()),
            vehicles: vec!["uav-1".into(), "uav-2".into()],
            calibrators: [("host-a".to_string(), vec!["uav-2".to_string()])].into(),
            producers: [("replay".to_string(), vec!["marker-1".to_string()])].into(),
            ground_stations: vec!["ground".into()],
            routers: vec!["router".into()],
            max_rate_hz: None,
        }
    }

    fn rules_of<'a>(acl: &'a Value, who: &str) -> Vec<&'a Value> {
        let ids: Vec<&str> = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["id"] == who)
            .unwrap()["rules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_str().unwrap())
            .collect();
        acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| ids.contains(&r["id"].as_str().unwrap()))
            .collect()
    }

    fn allowed_keys(acl: &Value, who: &str, message: &str) -> BTreeSet<String> {
        rules_of(acl, who)
            .into_iter()
            .filter(|r| {
                r["permission"] == "allow"
                    && r["flows"].as_array().unwrap().contains(&json!("ingress"))
                    && r["messages"].as_array().unwrap().contains(&json!(message))
            })
            .flat_map(|r| r["key_exprs"].as_array().unwrap().clone())
            .map(|k| k.as_str().unwrap().to_string())
            .collect()
    }

    #[test]
    fn each_identity_publishes_only_its_own_keys() {
        let acl = swarm().to_acl().unwrap();
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(
            allowed_keys(&acl, "uav-1", "put"),
            ["bs/t/uav-1/**".to_string()].into()
        );
        assert_eq!(
            allowed_keys(&acl, "replay", "put"),
            [
                "bs/t/marker-1/geo".to_string(),
                "bs/t/marker-1/alive".into()
            ]
            .into()
        );
        assert!(allowed_keys(&acl, "ground", "put").is_empty());
        // Only the ground station (and routers, which forward) may query point.
        assert!(allowed_keys(&acl, "uav-1", "query").contains("bs/t/*/calibration"));
        assert!(!allowed_keys(&acl, "uav-1", "query").contains("bs/t/**"));
        assert!(allowed_keys(&acl, "ground", "query").contains("bs/t/**"));
    }

    #[test]
    fn a_vehicle_with_a_calibrator_host_cannot_publish_its_calibration() {
        let acl = swarm().to_acl().unwrap();
        let denied: Vec<&Value> = rules_of(&acl, "uav-2")
            .into_iter()
            .filter(|r| r["permission"] == "deny")
            .collect();
        assert_eq!(denied.len(), 1, "{acl:#}");
        assert_eq!(
            denied[0]["key_exprs"],
            json!(["bs/t/uav-2/calibration", "bs/t/uav-2/status"])
        );
        assert!(
            allowed_keys(&acl, "host-a", "put").contains("bs/t/uav-2/calibration"),
            "{acl:#}"
        );
        // uav-1 calibrates itself: nothing denied.
        assert!(
            rules_of(&acl, "uav-1")
                .iter()
                .all(|r| r["permission"] == "allow")
        );
    }

    #[test]
    fn permissions_read_back_the_rules() {
        let s = swarm();
        let uav2 = s.permissions("uav-2").unwrap().unwrap();
        assert_eq!(uav2.roles, ["vehicle"]);
        assert_eq!(uav2.publish, ["bs/t/uav-2/**"]);
        assert_eq!(uav2.denied, ["bs/t/uav-2/calibration", "bs/t/uav-2/status"]);
        assert_eq!(uav2.query, ["bs/t/*/calibration", "bs/t/*/status"]);
        let replay = s.permissions("replay").unwrap().unwrap();
        assert_eq!(
            replay.publish,
            [
                "bs/t/marker-1/geo (put, liveliness_token)",
                "bs/t/marker-1/alive (put, liveliness_token)"
            ]
        );
        assert!(s.permissions("ground").unwrap().unwrap().publish.is_empty());
        assert_eq!(s.permissions("stranger").unwrap(), None);
    }

    #[test]
    fn zenoh_accepts_the_table() {
        let mut config = zenoh::Config::default();
        let acl = swarm().to_acl().unwrap();
        config
            .insert_json5("access_control", &acl.to_string())
            .unwrap();
        let text = format!("{config}");
        assert!(text.contains("publish-uav-1"), "{text}");
    }

    #[test]
    fn the_rate_limit_covers_every_key_a_member_may_put_and_zenoh_accepts_it() {
        let mut s = swarm();
        assert_eq!(s.to_downsampling().unwrap(), None);
        s.max_rate_hz = Some(0.0);
        assert_eq!(s.to_downsampling().unwrap(), None, "0 is no limit");
        s.max_rate_hz = Some(200.0);
        let limits = s.to_downsampling().unwrap().unwrap();
        let item = &limits[0];
        assert_eq!(item["flows"], json!(["ingress"]));
        let rules = item["rules"].as_array().unwrap();
        assert!(rules.iter().all(|r| r["freq"] == 200.0));
        let keys: BTreeSet<&str> = rules
            .iter()
            .map(|r| r["key_expr"].as_str().unwrap())
            .collect();
        // Exactly the keys some identity may put (the access table's), each once.
        let acl = s.to_acl().unwrap();
        let mut put: BTreeSet<String> = BTreeSet::new();
        for who in ["uav-1", "uav-2", "host-a", "replay"] {
            put.extend(allowed_keys(&acl, who, "put"));
        }
        for key in &keys {
            assert!(
                put.iter().any(|p| p == key
                    || p.strip_suffix("/**")
                        .is_some_and(|t| key.starts_with(&format!("{t}/")))),
                "{key} is not a key anyone may put"
            );
        }
        for key in [
            "bs/t/uav-1/geo",
            "bs/t/uav-1/calibration",
            "bs/t/uav-1/status",
            "bs/t/uav-1/target_fix",
            "bs/t/uav-2/calibration",
            "bs/t/marker-1/geo",
        ] {
            assert!(keys.contains(key), "{key} has no limit: {keys:?}");
        }
        assert_eq!(keys.len(), rules.len());
        let mut config = zenoh::Config::default();
        config
            .insert_json5("downsampling", &limits.to_string())
            .unwrap();
        assert!(format!("{config}").contains("per-member-rate"));
        for bad in [-1.0, f64::NAN, f64::INFINITY] {
            s.max_rate_hz = Some(bad);
            assert!(matches!(s.to_downsampling(), Err(AccessError::BadRate(_))));
        }
    }

    #[test]
    fn bad_names_are_named() {
        let mut s = swarm();
        s.vehicles.push("uav 3".into());
        let e = s.to_acl().unwrap_err().to_string();
        assert!(e.contains("uav 3"), "{e}");
        let mut s = swarm();
        s.routers.push("r/*".into());
        let e = s.to_acl().unwrap_err().to_string();
        assert!(e.contains("r/*"), "{e}");
        assert!(matches!(
            AccessSettings::default().to_acl(),
            Err(AccessError::Empty)
        ));
    }
}
