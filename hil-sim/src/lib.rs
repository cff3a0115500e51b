//! Hardware-in-the-loop simulator of the Apache head: scenes, ray casting, gas, the PTU plant
//! (with the real firmware in the loop), the LRF, the RMLD and the cameras.
