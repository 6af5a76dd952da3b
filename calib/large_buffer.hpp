#pragma once
// Room for a large array of readings, reserved with a hint that the kernel back it by 2 MB pages.
// A fit of 10⁶ readings first touches some 250 MB in 4 KB pages, a fault each: 64 000 faults, a
// tenth of the fit's time on a virtual machine. madvise is only advice: where it is refused (no
// transparent huge pages) nothing changes but the faults.
#include <sys/mman.h>

#include <cstddef>
#include <cstdint>

namespace magrig {

inline void prefer_huge_pages(const void* data, std::size_t bytes) {
  constexpr std::uintptr_t kHuge = std::uintptr_t{2} << 20;
  if (bytes < 2 * kHuge) return;  // small buffers: 4 KB pages waste less
  const auto at = reinterpret_cast<std::uintptr_t>(data);
  const std::uintptr_t begin = (at + kHuge - 1) & ~(kHuge - 1);
  const std::uintptr_t end = (at + bytes) & ~(kHuge - 1);
  if (end > begin) madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
}

// v.reserve(n), the new room advised as above (before anything is written to it).
template <typename Vector>
void reserve_large(Vector& v, std::size_t n) {
  v.reserve(n);
  prefer_huge_pages(v.data(), v.capacity() * sizeof(typename Vector::value_type));
}

}  // namespace magrig
