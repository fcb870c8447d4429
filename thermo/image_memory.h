// The process's allocator and image-sized buffers.
//
// Every comparison allocates a few dozen image-sized buffers (0.3–1.3 MB each) and frees them
// when it returns. glibc serves allocations above its mmap threshold with fresh mappings and
// gives trimmed heap memory back to the kernel, so each image would touch new pages. On the
// virtual machine this was measured on, a page fault cost ≈ 10 µs, and the gated comparison of
// one 640×512 view spent a third of its time in them (cfrp-bench thermo-seg: 34 → 24 ms).
// keep_image_buffers() raises both thresholds so that freed buffers are reused by the next
// image: call it once at the start of a process that processes images repeatedly (the
// daemon, the benchmarks, the evaluations). The memory kept is what the largest image step
// used (tens of MB).
#pragma once

namespace cfrp::thermo {

// mallopt(M_MMAP_THRESHOLD, 32 MiB) and mallopt(M_TRIM_THRESHOLD, 512 MiB). Returns false where
// the allocator refused (the process then runs as before, only slower).
bool keep_image_buffers();

}  // namespace cfrp::thermo
