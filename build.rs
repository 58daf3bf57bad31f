// The MuJoCo rpath build script, shared with worker/env (see there).
include!("worker/env/build.rs");
