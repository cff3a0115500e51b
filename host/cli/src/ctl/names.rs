//! The names `apache-ctl` prints for the protocol's fault bits (in tables and in `--json`);
//! states and job states print their protocol names (`as_str()`).

use apache_protocol::planner::HeadFault;

/// The names of the faults set in a `Status::faults` bit set, lowest bit first; bits
/// without a name are `fault_<code>`.
pub fn fault_names(bits: u32) -> Vec<String> {
    (1..=32u8)
        .map(HeadFault::from_u8)
        .filter(|f| bits & f.bit() != 0)
        .map(|f| match f {
            HeadFault::Unknown(code) => format!("fault_{code}"),
            known => known.as_str().to_owned(),
        })
        .collect()
}
