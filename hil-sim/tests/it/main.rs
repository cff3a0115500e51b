//! The simulator's integration tests in one binary: the firmware in the loop (closed loop and
//! its property test), the detection chain on simulated surveys, the ports, the scene loader
//! and ray caster, the world, and the segmentation on corpus-style scenes (labels against
//! the truth).

mod closed_loop;
mod closed_loop_prop;
mod detection;
mod ports;
mod props;
mod scene;
mod segmentation;
mod world;
