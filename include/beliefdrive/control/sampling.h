// Control-noise sampling for MPPI (paper section "Control Architecture": Colored MPPI, Vlahov et
// al. 2023): Gaussian white noise or colored noise drawn in frequency space, so that a sample keeps
// the sign of a turn for longer and complex manoeuvres become likely.
//
// Layouts: a control sequence is [T][U] row-major (time major, control minor); a batch of
// sequences is [N][T][U] (sample major), the layout runtime::RolloutRequest::controls reads.
//
// Colored noise of control k (power-law exponent beta_k): the one-sided spectrum of the T-step
// sequence at the rfft frequencies f_j = j / (T dt), j = 0..T/2, is given the amplitude
// f_j^(-beta_k / 2), with f_j raised to f_min where it is below (f_min defaults to the lowest
// non-zero frequency 1 / (T dt), and f_0 = 0 is always raised), random Gaussian real and imaginary
// parts (the imaginary parts at f = 0 and, for even T, at the Nyquist frequency are zero, as a real
// signal requires, and their real parts are scaled by sqrt(2) so that every bin has the same expected
// power), transformed back by an inverse FFT (kissfft's C++ template from Debian's libkissfft-dev,
// BSD-3-Clause, in float on SIMD lanes: one lane per sample, two controls per complex transform;
// src/control/colored_kernel.h), and normalised by the analytic standard deviation of that process, so that every time
// step has unit variance before the scaling by std_dev[k]. beta = 0 is white noise, 1 pink, 2 brown.
// (The method of Timmer & Koenig 1995 as the `colorednoise` package implements it.)
//
// Offset removal (remove_initial_offset, decay d = offset_decay in [0, 1]): each sample's noise is
// reduced by e_0 d^t (e_0 its own value at t = 0), so the first command stays at the nominal and
// the deviation grows along the horizon (d = 1 removes the constant offset e_0 from every step).
// Our reading of MPPI-Generic's colored-noise offset decay; off by default.
//
// Samples:
//   sample 0                 the nominal sequence itself (no noise)
//   samples 1 .. N_z         zero-mean samples: the noise alone, v = clamp(e) (N_z = floor(
//                            zero_mean_fraction * (N - 1)))
//   the next N_p             primitive samples: noise around a constant command, v = clamp(c_m + e),
//                            m cycling through `primitives` (N_p = floor(primitive_fraction * (N - 1)),
//                            at most N - 1 - N_z; 0 without primitives)
//   the others               v = clamp(nominal + e)
// Primitives are for manoeuvres that no sample near the nominal reaches: from standstill, a
// U-turn needs full lock and throttle for seconds, about 3 sigma of the steering noise away from a
// nominal that stands (docs/control.md, "Sampling").
// clamp() applies the control limits u_min[k] <= v <= u_max[k] (compared in float). A non-finite
// nominal entry is not clamped: it stays non-finite in the samples built on it (the controller
// gives such samples infinite cost).
//
// Determinism: sample n of iteration i draws from the stream math::StreamSeed(seed, i, n), so the
// result is the same bit for bit for a (seed, iteration), whatever the thread count. The normals
// are both outputs of a float Box-Muller pair, computed by the widest kernel the CPU runs
// (normal_kernel.h): machines with different instruction sets agree to float rounding.
#pragma once

#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

namespace beliefdrive::runtime {
enum class Isa;  // runtime/belief_model.h
}  // namespace beliefdrive::runtime

namespace beliefdrive::control {

enum class NoiseKind { kGaussian, kColored };

struct SamplingOptions {
  NoiseKind kind = NoiseKind::kColored;
  /// Per control (U entries each): standard deviation of the noise, power-law exponent (colored
  /// only; >= 0), and the control limits (u_min <= u_max).
  std::vector<double> std_dev = {0.3, 0.3, 0.35};
  std::vector<double> exponent = {1.0, 1.0, 1.5};
  std::vector<double> u_min = {0.0, 0.0, -1.0};
  std::vector<double> u_max = {1.0, 1.0, 1.0};
  /// Lowest frequency of the colored spectrum [Hz]; <= 0 means 1 / (T dt).
  double f_min = 0.0;
  /// Offset removal (file comment): when remove_initial_offset, e_t -= e_0 offset_decay^t.
  bool remove_initial_offset = false;
  double offset_decay = 0.9;
  /// Fraction of the samples 1..N-1 that are zero-mean (noise only), in [0, 1].
  double zero_mean_fraction = 0.1;
  /// Constant commands [U] that a fraction of the samples are drawn around (file comment); each
  /// within the control limits. Empty: none.
  std::vector<std::vector<double>> primitives;
  /// Fraction of the samples 1..N-1 drawn around the primitives, in [0, 1]; with
  /// zero_mean_fraction at most 1.
  double primitive_fraction = 0.0;
  /// [m/s] for the caller that knows the speed (drive::RunDrive): the primitives are drawn only
  /// while |v_x| is below this (Mppi::set_primitives_active); 0: always. Near the nominal is
  /// where a moving plan improves; the primitive samples cost speed on a winding course
  /// (docs/control.md, "Sampling").
  double primitive_below_speed = 0.0;
  double dt = 0.02;  ///< [s] control step

  int controls() const { return static_cast<int>(std_dev.size()); }
  /// False with a reason naming the field (e.g. "std_dev[2]: must be >= 0") unless every vector has
  /// the same size >= 1, std_dev >= 0, exponent >= 0 and finite, u_min <= u_max, all finite,
  /// 0 <= offset_decay <= 1, 0 <= zero_mean_fraction <= 1, 0 <= primitive_fraction <= 1 -
  /// zero_mean_fraction, every primitive U finite values within the limits, primitive_below_speed
  /// finite and >= 0, dt > 0, f_min finite.
  bool IsValid(std::string* error) const;
};

/// Draws [N][T][U] control batches around a nominal sequence. Holds precomputed spectra and FFT
/// plans for one horizon; Sample() allocates nothing once the horizon and thread count are stable
/// (per-thread FFT buffers are reused). Not thread-safe itself (one sampler per controller); Sample() runs its own
/// parallel loop.
class ControlSampler {
 public:
  /// @throws std::invalid_argument (IsValid's message) for invalid options.
  explicit ControlSampler(SamplingOptions options);
  /// With the kernels of `isa` (normals and colored noise; kAuto: the widest this CPU runs, as the
  /// other constructor). @throws std::invalid_argument if the CPU cannot run it.
  ControlSampler(SamplingOptions options, runtime::Isa isa);
  ~ControlSampler();
  ControlSampler(ControlSampler&&) noexcept;
  ControlSampler& operator=(ControlSampler&&) noexcept;

  const SamplingOptions& options() const { return options_; }

  /// Number of zero-mean samples for N samples (file comment).
  int ZeroMeanSamples(int samples) const;
  /// Number of primitive samples for N samples (file comment); they follow the zero-mean ones.
  int PrimitiveSamples(int samples) const;

  /// Fills out [samples][horizon][U] (see the file comment) for iteration `iteration` of stream
  /// `seed`. Parallel over samples (TBB, at most `threads` threads); results independent of it.
  /// @param nominal [horizon][U]
  /// @param unclamped optional (empty or the size of out): the same samples before the control
  ///        limits (nominal + e, or e for zero-mean samples), for an MPPI update whose average is
  ///        not biased by the clamp (mppi.h).
  /// @throws std::invalid_argument if nominal.size() != horizon * U, out.size() (or a non-empty
  ///         unclamped.size()) != samples * horizon * U, samples < 1, horizon < 1 or threads < 1.
  /// @param primitives false: the primitive samples are drawn around the nominal like the rest
  ///        (the same noise), as without primitives.
  void Sample(std::span<const float> nominal, int samples, int horizon, uint64_t seed, uint64_t iteration,
              std::span<float> out, int threads = 1, std::span<float> unclamped = {}, bool primitives = true);

  /// The unit-variance noise of one sample and control before scaling, clamping and offset removal
  /// (the colored or white sequence of length horizon), from the stream `key`: exactly the e that
  /// Sample() uses for this control in the sample whose stream key is `key` (every control takes
  /// horizon Normal() draws, controls in order 0..U-1). For tests of the spectrum and for users who
  /// want the raw noise.
  /// @throws std::invalid_argument if control is not in [0, U), horizon < 1 or out.size() != horizon.
  void UnitNoise(int control, int horizon, uint64_t key, std::span<double> out);

 private:
  struct Impl;
  SamplingOptions options_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace beliefdrive::control
