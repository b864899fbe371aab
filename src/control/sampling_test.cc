#include "beliefdrive/control/sampling.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <complex>
#include <cstdint>
#include <cstdio>
#include <limits>
#include <numbers>
#include <span>
#include <stdexcept>
#include <string>
#include <vector>

#include "beliefdrive/math/rng.h"
#include "beliefdrive/runtime/belief_model.h"

namespace beliefdrive::control {
namespace {

constexpr double kPi = std::numbers::pi;

/// The kernels this CPU runs (the sampler's normals and colored noise exist per ISA).
std::vector<runtime::Isa> Isas() {
  std::vector<runtime::Isa> out;
  for (runtime::Isa isa : {runtime::Isa::kSse2, runtime::Isa::kAvx2, runtime::Isa::kAvx512})
    if (runtime::IsaSupported(isa)) out.push_back(isa);
  return out;
}

/// Limits far outside the noise, so that nothing is clamped.
SamplingOptions Unclamped(NoiseKind kind = NoiseKind::kColored) {
  SamplingOptions o;
  o.kind = kind;
  o.u_min = {-100.0, -100.0, -100.0};
  o.u_max = {100.0, 100.0, 100.0};
  return o;
}

/// A nominal [T][3] that varies over time and stays inside the default limits.
std::vector<float> Nominal(int T) {
  std::vector<float> u(static_cast<std::size_t>(T) * 3);
  for (int t = 0; t < T; ++t) {
    u[3 * t + 0] = static_cast<float>(0.5 + 0.2 * std::sin(0.05 * t));
    u[3 * t + 1] = 0.25f;
    u[3 * t + 2] = static_cast<float>(-0.4 + 0.3 * std::cos(0.03 * t));
  }
  return u;
}

std::vector<float> SampleBatch(ControlSampler& s, const std::vector<float>& nominal, int N, int T, uint64_t seed,
                               uint64_t iteration, int threads = 1) {
  std::vector<float> out(static_cast<std::size_t>(N) * T * 3);
  s.Sample(nominal, N, T, seed, iteration, out, threads);
  return out;
}

float At(const std::vector<float>& out, int T, int n, int t, int k) {
  return out[(static_cast<std::size_t>(n) * T + t) * 3 + k];
}

/// The stream's normals as normal_kernel.h documents them: pair p of stream values gives the 24-bit
/// uniforms u1 in (0, 1], u2 in [0, 1) and r cos(2 pi u2), r sin(2 pi u2), r = sqrt(-2 log u1), in
/// double here (the kernel computes in float: agreement to float rounding, ~1e-6).
class ReferenceNormals {
 public:
  ReferenceNormals(uint64_t key, int T, int skip_controls) : rng_(key), T_(T) {
    for (int i = 0; i < skip_controls * 2 * ((T + 1) / 2); ++i) rng_();
  }
  /// The next normal of the current control; a control of odd T discards its last sine.
  double Next() {
    if (used_ == T_) {  // a new control starts on a fresh pair
      used_ = 0;
      have_ = false;
    }
    ++used_;
    if (have_) {
      have_ = false;
      return sine_;
    }
    const double u1 = 1.0 - static_cast<double>(rng_() >> 40) * 0x1p-24, u2 = static_cast<double>(rng_() >> 40) * 0x1p-24;
    const double r = std::sqrt(-2.0 * std::log(u1));
    sine_ = r * std::sin(2.0 * kPi * u2);
    have_ = true;
    return r * std::cos(2.0 * kPi * u2);
  }

 private:
  math::Rng rng_;
  int T_;
  int used_ = 0;
  bool have_ = false;
  double sine_ = 0.0;
};

/// The spec of the file comment written out with a direct O(T^2) inverse DFT: amplitudes
/// max(1, f_j / f_lo)^(-beta/2), X_0 and X_Nyquist = sqrt(2) a z (real), X_j = a (z1 + i z2), drawn
/// in that order from the stream's normals (ReferenceNormals) after `control` controls, x_t = sum over the full
/// Hermitian spectrum of X_j e^(2 pi i j t / T), divided by its analytic standard deviation.
std::vector<double> ReferenceColored(double beta, double f_min, double dt, int control, int T, uint64_t key) {
  ReferenceNormals rng(key, T, control);
  const int bins = T / 2 + 1;
  const bool even = T % 2 == 0;
  const double f_lo = f_min > 0.0 ? f_min : 1.0 / (T * dt);
  std::vector<std::complex<double>> X(static_cast<std::size_t>(T));
  double var = 0.0;
  for (int j = 0; j < bins; ++j) {
    const double f = std::max(j / (T * dt), f_lo);
    const double a = std::pow(f / f_lo, -beta / 2.0);
    const bool real_only = j == 0 || (even && j == T / 2);
    if (real_only) {
      X[j] = std::numbers::sqrt2 * a * rng.Next();
      var += 2.0 * a * a;
    } else {
      const double re = a * rng.Next();
      X[j] = {re, a * rng.Next()};
      X[T - j] = std::conj(X[j]);
      var += 4.0 * a * a;
    }
  }
  std::vector<double> x(static_cast<std::size_t>(T));
  for (int t = 0; t < T; ++t) {
    std::complex<double> sum = 0.0;
    for (int j = 0; j < T; ++j) sum += X[j] * std::polar(1.0, 2.0 * kPi * ((static_cast<int64_t>(j) * t) % T) / T);
    x[t] = sum.real() / std::sqrt(var);
  }
  return x;
}

TEST(ControlSampler, ColoredNoiseMatchesTheDirectInverseDft) {
  // Odd sizes, sizes 2 mod 4 and multiples of 4 take different kissfft paths; T = 1 has no FFT.
  for (runtime::Isa isa : Isas())
  for (double f_min : {0.0, 0.05, 2.0}) {
    SamplingOptions o = Unclamped();
    o.exponent = {0.0, 1.0, 1.7};
    o.f_min = f_min;
    ControlSampler s(o, isa);
    for (int T : {1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 250, 256}) {
      for (int k = 0; k < 3; ++k) {
        const uint64_t key = math::StreamSeed(11, static_cast<uint64_t>(T), static_cast<uint64_t>(k));
        std::vector<double> e(static_cast<std::size_t>(T));
        s.UnitNoise(k, T, key, e);
        const std::vector<double> ref = ReferenceColored(o.exponent[k], f_min, o.dt, k, T, key);
        for (int t = 0; t < T; ++t)
          ASSERT_NEAR(e[t], ref[t], 2e-5) << runtime::IsaName(isa) << " T " << T << " control " << k << " t " << t
                                          << " f_min " << f_min;
      }
    }
  }
}

TEST(ControlSampler, ControlsArePairedForAnyControlCount) {
  // Sample() pairs the controls with noise two per complex transform; with U = 1, 2, 4 and 5
  // controls (one left alone for odd U) and one without noise, every control's noise is the
  // direct inverse DFT of its own stream's spectrum, and a control with std_dev 0 has none.
  const int T = 40, N = 21;
  for (runtime::Isa isa : Isas())
    for (int U : {1, 2, 4, 5}) {
      SamplingOptions o;
      o.std_dev.assign(U, 0.4);
      o.exponent.assign(U, 1.3);
      o.u_min.assign(U, -100.0);
      o.u_max.assign(U, 100.0);
      o.zero_mean_fraction = 1.0;  // the noise alone
      const int silent = U >= 4 ? 2 : -1;
      if (silent >= 0) o.std_dev[silent] = 0.0;
      ControlSampler s(o, isa);
      std::vector<float> nominal(static_cast<std::size_t>(T) * U, 0.0f), out(nominal.size() * N);
      s.Sample(nominal, N, T, 5, 6, out, 2);
      for (int n = 1; n < N; ++n)
        for (int k = 0; k < U; ++k) {
          const std::vector<double> ref =
              ReferenceColored(o.exponent[k], 0.0, o.dt, k, T, math::StreamSeed(5, 6, static_cast<uint64_t>(n)));
          for (int t = 0; t < T; ++t) {
            const float v = out[(static_cast<std::size_t>(n) * T + t) * U + k];
            if (k == silent) {
              ASSERT_EQ(v, 0.0f) << U << " " << n << " " << t;
            } else {
              ASSERT_NEAR(v, o.std_dev[k] * ref[t], 1e-5)
                  << runtime::IsaName(isa) << " U " << U << " sample " << n << " control " << k << " t " << t;
            }
          }
        }
    }
}

TEST(ControlSampler, WhiteNoiseIsTheStreamsNormals) {
  // kGaussian: control k of the sample with key K is the stream's normals of that control (both
  // Box-Muller outputs of each pair), to the accuracy of xsimd's log/sin/cos against libm's.
  for (runtime::Isa isa : Isas())
  for (int T : {37, 40}) {
    ControlSampler s(Unclamped(NoiseKind::kGaussian), isa);
    const uint64_t key = math::StreamSeed(3, 4, 5);
    for (int k = 0; k < 3; ++k) {
      ReferenceNormals rng(key, T, k);
      std::vector<double> e(T);
      s.UnitNoise(k, T, key, e);
      for (int t = 0; t < T; ++t) EXPECT_NEAR(e[t], rng.Next(), 4e-6) << runtime::IsaName(isa) << " " << k << " " << t;
    }
  }
}

// Test 1: the averaged periodogram falls as f^-beta; every time step has unit variance.
TEST(ControlSampler, PowerSpectrumSlopeAndUnitVariance) {
  constexpr int T = 256, kSpectra = 400, kVarianceSequences = 4000;
  SamplingOptions o = Unclamped();
  o.exponent = {0.0, 1.0, 2.0};
  o.dt = 0.02;
  ControlSampler s(o);
  std::vector<double> cos_table(T), sin_table(T);
  for (int m = 0; m < T; ++m) {
    cos_table[m] = std::cos(2.0 * kPi * m / T);
    sin_table[m] = std::sin(2.0 * kPi * m / T);
  }
  std::vector<double> e(T);
  for (int k = 0; k < 3; ++k) {
    const double beta = o.exponent[k];
    std::vector<double> power(T / 2 + 1, 0.0);
    for (int i = 0; i < kSpectra; ++i) {
      s.UnitNoise(k, T, math::StreamSeed(2024, static_cast<uint64_t>(k), static_cast<uint64_t>(i)), e);
      for (int j = 1; j <= T / 2; ++j) {
        double re = 0.0, im = 0.0;
        for (int t = 0; t < T; ++t) {
          re += e[t] * cos_table[(j * t) % T];
          im -= e[t] * sin_table[(j * t) % T];
        }
        power[j] += (re * re + im * im) / kSpectra;
      }
    }
    // Least squares of log P on log f over the non-zero frequencies (all >= f_min = 1 / (T dt)).
    double sx = 0.0, sy = 0.0, sxx = 0.0, sxy = 0.0;
    const int m = T / 2;
    for (int j = 1; j <= m; ++j) {
      const double x = std::log(j / (T * o.dt)), y = std::log(power[j]);
      sx += x;
      sy += y;
      sxx += x * x;
      sxy += x * y;
    }
    const double slope = (m * sxy - sx * sy) / (m * sxx - sx * sx);
    RecordProperty("slope_beta_" + std::to_string(static_cast<int>(beta)), std::to_string(slope));
    std::printf("exponent %.1f: periodogram slope %.4f\n", beta, slope);
    EXPECT_NEAR(slope, -beta, 0.15) << "exponent " << beta;

    // Variance per time step over many sequences (the process has mean 0), and its average.
    std::vector<double> var(T, 0.0);
    for (int i = 0; i < kVarianceSequences; ++i) {
      s.UnitNoise(k, T, math::StreamSeed(77, static_cast<uint64_t>(k), static_cast<uint64_t>(i)), e);
      for (int t = 0; t < T; ++t) var[t] += e[t] * e[t] / kVarianceSequences;
    }
    double mean_var = 0.0;
    for (int t = 0; t < T; ++t) mean_var += var[t] / T;
    std::printf("exponent %.1f: mean variance %.4f, t=0 %.4f, t=T/2 %.4f, t=T-1 %.4f\n", beta, mean_var, var[0],
                var[T / 2], var[T - 1]);
    EXPECT_NEAR(mean_var, 1.0, 0.04) << "exponent " << beta;
    // Each step separately (4000 values: standard error about 2.2%).
    for (int t = 0; t < T; ++t) EXPECT_NEAR(var[t], 1.0, 0.12) << "exponent " << beta << " t " << t;
  }
}

// Test 2: bit-identical for a (seed, iteration) whatever the thread count; different otherwise.
TEST(ControlSampler, DeterministicPerSeedAndIterationAndIndependentOfThreads) {
  for (NoiseKind kind : {NoiseKind::kColored, NoiseKind::kGaussian}) {
    SamplingOptions o;
    o.kind = kind;
    o.remove_initial_offset = true;
    ControlSampler s(o);
    const int N = 203, T = 50;
    const std::vector<float> nominal = Nominal(T);
    const std::vector<float> a = SampleBatch(s, nominal, N, T, 42, 7, 1);
    EXPECT_EQ(a, SampleBatch(s, nominal, N, T, 42, 7, 1));  // the reused workspaces hold no state
    EXPECT_EQ(a, SampleBatch(s, nominal, N, T, 42, 7, 2));
    EXPECT_EQ(a, SampleBatch(s, nominal, N, T, 42, 7, 3));
    // A horizon change rebuilds the spectra; coming back gives the same numbers.
    EXPECT_EQ(SampleBatch(s, Nominal(64), N, 64, 42, 7, 2).size(), static_cast<std::size_t>(N) * 64 * 3);
    EXPECT_EQ(a, SampleBatch(s, nominal, N, T, 42, 7, 3));
    ControlSampler fresh(o);
    EXPECT_EQ(a, SampleBatch(fresh, nominal, N, T, 42, 7, 2));
    // Sample n of a larger batch is the same sample n (its stream depends on n only), where it is a
    // noise-around-nominal sample in both batches.
    const std::vector<float> larger = SampleBatch(s, nominal, 2 * N - 1, T, 42, 7, 2);
    ASSERT_LT(s.ZeroMeanSamples(2 * N - 1), N - 1);
    for (int n = s.ZeroMeanSamples(2 * N - 1) + 1; n < N; ++n)
      for (int t = 0; t < T; ++t)
        for (int k = 0; k < 3; ++k) ASSERT_EQ(At(larger, T, n, t, k), At(a, T, n, t, k));
    const std::vector<float> other_iteration = SampleBatch(s, nominal, N, T, 42, 8, 1);
    const std::vector<float> other_seed = SampleBatch(s, nominal, N, T, 43, 7, 1);
    EXPECT_NE(a, other_iteration);
    EXPECT_NE(a, other_seed);
    // Not just one value: most noisy entries differ.
    int differ = 0, noisy = 0;
    for (int n = 1; n < N; ++n)
      for (int t = 1; t < T; ++t)
        for (int k = 0; k < 3; ++k) {
          ++noisy;
          differ += At(a, T, n, t, k) != At(other_iteration, T, n, t, k);
        }
    EXPECT_GT(differ, noisy * 9 / 10);
  }
}

// Test 3: sample 0 is the nominal, the zero-mean samples centre on 0, limits hold, std_dev 0 gives
// the clamped nominal, the measured std matches std_dev.
TEST(ControlSampler, LayoutOfTheSamples) {
  const int T = 40;
  const std::vector<float> nominal = Nominal(T);
  {
    SamplingOptions o = Unclamped();
    o.zero_mean_fraction = 0.5;
    o.std_dev = {0.3, 0.2, 0.35};
    ControlSampler s(o);
    const int N = 4001;
    ASSERT_EQ(s.ZeroMeanSamples(N), 2000);
    const std::vector<float> out = SampleBatch(s, nominal, N, T, 5, 1, 2);
    for (int t = 0; t < T; ++t)
      for (int k = 0; k < 3; ++k) ASSERT_EQ(At(out, T, 0, t, k), nominal[3 * t + k]);
    for (int k = 0; k < 3; ++k) {
      double sd_sum = 0.0;
      for (int t = 0; t < T; ++t) {
        double zero_mean = 0.0, around = 0.0, around_sq = 0.0;
        for (int n = 1; n <= 2000; ++n) zero_mean += At(out, T, n, t, k) / 2000.0;
        for (int n = 2001; n < N; ++n) {
          const double d = At(out, T, n, t, k) - nominal[3 * t + k];
          around += d / 2000.0;
          around_sq += d * d / 2000.0;
        }
        // Standard error of a mean of 2000: 0.35 / 45 = 0.008; the nominal is >= 0.1 away from 0.
        EXPECT_NEAR(zero_mean, 0.0, 0.04) << k << " " << t;
        EXPECT_GT(std::abs(zero_mean - nominal[3 * t + k]), 0.08) << k << " " << t;
        EXPECT_NEAR(around, 0.0, 0.04) << k << " " << t;
        sd_sum += std::sqrt(around_sq);
      }
      EXPECT_NEAR(sd_sum / T, o.std_dev[k], 0.03 * o.std_dev[k]) << "control " << k;
    }
  }
  for (NoiseKind kind : {NoiseKind::kColored, NoiseKind::kGaussian}) {
    // Default (tight) limits, a larger std so that clamping happens, and std 0 for control 1.
    SamplingOptions o;
    o.kind = kind;
    o.std_dev = {0.8, 0.0, 0.9};
    o.zero_mean_fraction = 0.2;
    ControlSampler s(o);
    const int N = 500;
    const int zero_mean = s.ZeroMeanSamples(N);
    ASSERT_EQ(zero_mean, 99);
    const std::vector<float> out = SampleBatch(s, nominal, N, T, 9, 3, 3);
    int clamped = 0;
    for (int n = 0; n < N; ++n)
      for (int t = 0; t < T; ++t)
        for (int k = 0; k < 3; ++k) {
          const float v = At(out, T, n, t, k);
          ASSERT_GE(v, static_cast<float>(o.u_min[k]));
          ASSERT_LE(v, static_cast<float>(o.u_max[k]));
          clamped += v == static_cast<float>(o.u_min[k]) || v == static_cast<float>(o.u_max[k]);
        }
    EXPECT_GT(clamped, N * T / 10);  // the limits were exercised
    for (int n = 1; n < N; ++n)
      for (int t = 0; t < T; ++t) {
        // std 0: exactly clamp(nominal) (the nominal is inside the limits) or clamp(0) = 0.
        const float expected = n <= zero_mean ? 0.0f : nominal[3 * t + 1];
        ASSERT_EQ(At(out, T, n, t, 1), expected) << n << " " << t;
      }
  }
}

TEST(ControlSampler, ZeroMeanSampleCount) {
  SamplingOptions o;
  o.zero_mean_fraction = 0.1;
  ControlSampler s(o);
  EXPECT_EQ(s.ZeroMeanSamples(1), 0);
  EXPECT_EQ(s.ZeroMeanSamples(10), 0);
  EXPECT_EQ(s.ZeroMeanSamples(11), 1);
  EXPECT_EQ(s.ZeroMeanSamples(1001), 100);
  o.zero_mean_fraction = 0.29;
  EXPECT_EQ(ControlSampler(o).ZeroMeanSamples(101), 29);  // 0.29 * 100 rounds to 28.999999999999996
  o.zero_mean_fraction = 1.0;
  EXPECT_EQ(ControlSampler(o).ZeroMeanSamples(50), 49);
  o.zero_mean_fraction = 0.0;
  EXPECT_EQ(ControlSampler(o).ZeroMeanSamples(50), 0);
}

// Primitive samples: after the zero-mean ones, cycling through the primitives, each the same noise
// as that sample index draws without them, around the constant command instead of the nominal;
// every other sample is unchanged bit for bit.
TEST(ControlSampler, PrimitiveSamplesAreTheNoiseAroundConstantCommands) {
  const int T = 30, N = 201;
  const std::vector<float> nominal = Nominal(T);
  for (NoiseKind kind : {NoiseKind::kColored, NoiseKind::kGaussian}) {
    SamplingOptions plain = Unclamped(kind);
    plain.zero_mean_fraction = 0.1;
    SamplingOptions with = plain;
    with.primitives = {{0.3, 0.0, -1.0}, {0.3, 0.0, 1.0}, {0.6, 0.0, 0.0}};
    with.primitive_fraction = 0.15;
    ControlSampler a(plain), b(with);
    ASSERT_EQ(b.ZeroMeanSamples(N), 20);
    ASSERT_EQ(b.PrimitiveSamples(N), 30);
    EXPECT_EQ(a.PrimitiveSamples(N), 0);
    std::vector<float> out_a(static_cast<std::size_t>(N) * T * 3), out_b(out_a.size()), raw_b(out_a.size());
    a.Sample(nominal, N, T, 7, 2, out_a, 1);
    // Primitives off for this call (a moving vehicle, primitive_below_speed): the plain samples.
    b.Sample(nominal, N, T, 7, 2, out_b, 2, raw_b, false);
    ASSERT_EQ(out_a, out_b);
    b.Sample(nominal, N, T, 7, 2, out_b, 2, raw_b);
    for (int n = 0; n < N; ++n)
      for (int t = 0; t < T; ++t)
        for (int k = 0; k < 3; ++k) {
          const float va = At(out_a, T, n, t, k), vb = At(out_b, T, n, t, k);
          if (n <= 20 || n > 50) {
            ASSERT_EQ(va, vb) << n << " " << t << " " << k;
            continue;
          }
          // Without primitives sample n was nominal + e: the same e around c_m.
          const double c = with.primitives[static_cast<std::size_t>(n - 21) % 3][static_cast<std::size_t>(k)];
          const float e = va - nominal[3 * t + k];
          ASSERT_NEAR(vb, c + e, 2e-6) << n << " " << t << " " << k;
          ASSERT_EQ(At(raw_b, T, n, t, k), vb);  // unclamped limits here
        }
  }
  // With the default limits the primitive samples are clamped like the others; the fractions
  // share the N - 1 samples.
  SamplingOptions o;
  o.primitives = {{1.0, 0.0, -1.0}};
  o.zero_mean_fraction = 0.5;
  o.primitive_fraction = 0.5;
  ControlSampler s(o);
  EXPECT_EQ(s.ZeroMeanSamples(101) + s.PrimitiveSamples(101), 100);
  const std::vector<float> out = SampleBatch(s, nominal, 101, T, 3, 1);
  for (int n = 51; n <= 100; ++n)
    for (int t = 0; t < T; ++t) {
      ASSERT_LE(At(out, T, n, t, 0), 1.0f);
      ASSERT_GE(At(out, T, n, t, 2), -1.0f);
    }
  double steer = 0.0;
  for (int n = 51; n <= 100; ++n) steer += At(out, T, n, T / 2, 2) / 50.0;
  EXPECT_LT(steer, -0.6) << "around full left lock, clamped at -1";
}

// Test 4: offset removal e_t - e_0 d^t, checked against UnitNoise of each sample's stream.
TEST(ControlSampler, InitialOffsetRemoval) {
  const int T = 30, N = 61;  // a partial last group for every register width
  const uint64_t seed = 17, iteration = 4;
  const std::vector<float> nominal = Nominal(T);
  for (NoiseKind kind : {NoiseKind::kColored, NoiseKind::kGaussian}) {
    for (double decay : {1.0, 0.5}) {
      for (bool remove : {true, false}) {
       for (runtime::Isa isa : Isas()) {
        SamplingOptions o = Unclamped(kind);
        o.remove_initial_offset = remove;
        o.offset_decay = decay;
        ControlSampler s(o, isa);
        const std::vector<float> out = SampleBatch(s, nominal, N, T, seed, iteration, 2);
        const int zero_mean = s.ZeroMeanSamples(N);
        ASSERT_EQ(zero_mean, 6);
        std::vector<double> e(T);
        for (int n = 1; n < N; ++n)
          for (int k = 0; k < 3; ++k) {
            s.UnitNoise(k, T, math::StreamSeed(seed, iteration, static_cast<uint64_t>(n)), e);
            const double base0 = n <= zero_mean ? 0.0 : nominal[k];
            if (remove) {
              ASSERT_EQ(At(out, T, n, 0, k), static_cast<float>(base0)) << "the noise at t = 0 is removed";
            } else {
              ASSERT_NE(At(out, T, n, 0, k), static_cast<float>(base0));
            }
            for (int t = 0; t < T; ++t) {
              const double base = n <= zero_mean ? 0.0 : nominal[3 * t + k];
              const double removed = remove ? e[0] * std::pow(decay, t) : 0.0;
              const double expected = base + o.std_dev[k] * (e[t] - removed);
              ASSERT_NEAR(At(out, T, n, t, k), expected, 2e-6) << runtime::IsaName(isa) << " " << n << " " << k << " " << t;
            }
          }
       }
      }
    }
  }
}

TEST(ControlSampler, EveryKernelGivesTheSameSamples) {
  // The SSE2, AVX2 and AVX-512 kernels (4, 8 and 16 samples per colored-noise group) against the
  // widest: partial groups (N = 203), groups that mix zero-mean, primitive and nominal samples,
  // clamping, offset removal, a control without noise, and non-finite nominal entries. They agree
  // to float rounding (xsimd's log and sin/cos per ISA, the FFT's sums), and on which entries are
  // not finite.
  const int N = 203, T = 50;
  std::vector<float> nominal = Nominal(T);
  nominal[3 * 7 + 1] = std::numeric_limits<float>::quiet_NaN();
  nominal[3 * 9 + 2] = -std::numeric_limits<float>::infinity();
  for (NoiseKind kind : {NoiseKind::kColored, NoiseKind::kGaussian}) {
    SamplingOptions o;
    o.kind = kind;
    o.std_dev = {0.5, 0.0, 0.9};
    o.remove_initial_offset = true;
    o.offset_decay = 0.8;
    o.zero_mean_fraction = 0.1;
    o.primitives = {{0.3, 0.0, -1.0}, {0.6, 0.0, 0.5}};
    o.primitive_fraction = 0.1;
    std::vector<float> reference, reference_raw;
    for (runtime::Isa isa : Isas()) {
      ControlSampler s(o, isa);
      std::vector<float> out(static_cast<std::size_t>(N) * T * 3), raw(out.size());
      s.Sample(nominal, N, T, 9, 3, out, 2, raw);
      if (reference.empty()) {
        reference = out;
        reference_raw = raw;
        continue;
      }
      for (std::size_t i = 0; i < out.size(); ++i) {
        ASSERT_EQ(std::isfinite(out[i]), std::isfinite(reference[i])) << runtime::IsaName(isa) << " " << i;
        if (std::isfinite(out[i])) {
          ASSERT_NEAR(out[i], reference[i], 2e-5) << runtime::IsaName(isa) << " " << i;
          ASSERT_NEAR(raw[i], reference_raw[i], 2e-5) << runtime::IsaName(isa) << " " << i;
        }
      }
    }
  }
}

TEST(ControlSampler, NonFiniteNominalPropagates) {
  const int T = 10, N = 30;
  std::vector<float> nominal = Nominal(T);
  nominal[3 * 4 + 2] = std::numeric_limits<float>::quiet_NaN();
  nominal[3 * 6 + 0] = std::numeric_limits<float>::infinity();
  SamplingOptions o;
  o.zero_mean_fraction = 0.5;
  ControlSampler s(o);
  std::vector<float> out(static_cast<std::size_t>(N) * T * 3);
  ASSERT_NO_THROW(s.Sample(nominal, N, T, 1, 1, out, 2));
  const int zero_mean = s.ZeroMeanSamples(N);
  for (int n = 0; n < N; ++n) {
    const bool uses_nominal = n == 0 || n > zero_mean;
    EXPECT_EQ(std::isnan(At(out, T, n, 4, 2)), uses_nominal) << n;
    EXPECT_EQ(std::isinf(At(out, T, n, 6, 0)), uses_nominal) << n;
    // The other entries stay finite and within the limits.
    for (int t = 0; t < T; ++t)
      for (int k = 0; k < 3; ++k)
        if (!((t == 4 && k == 2) || (t == 6 && k == 0))) {
          EXPECT_GE(At(out, T, n, t, k), o.u_min[k]);
          EXPECT_LE(At(out, T, n, t, k), o.u_max[k]);
        }
  }
}

// Test 5: every invalid field is named; Sample rejects wrong sizes.
TEST(ControlSampler, ValidationNamesTheField) {
  std::string error;
  EXPECT_TRUE(SamplingOptions{}.IsValid(&error)) << error;
  struct Case {
    const char* field;
    void (*mutate)(SamplingOptions&);
  };
  const Case cases[] = {
      {"std_dev[1]", [](SamplingOptions& o) { o.std_dev[1] = -0.1; }},
      {"std_dev[2]", [](SamplingOptions& o) { o.std_dev[2] = std::numeric_limits<double>::quiet_NaN(); }},
      {"std_dev", [](SamplingOptions& o) { o.std_dev.clear(); }},
      {"exponent", [](SamplingOptions& o) { o.exponent.push_back(1.0); }},
      {"u_min", [](SamplingOptions& o) { o.u_min.pop_back(); }},
      {"u_max", [](SamplingOptions& o) { o.u_max = {1.0}; }},
      {"exponent[0]", [](SamplingOptions& o) { o.exponent[0] = -1.0; }},
      {"exponent[2]", [](SamplingOptions& o) { o.exponent[2] = std::numeric_limits<double>::infinity(); }},
      {"u_min[2]", [](SamplingOptions& o) { o.u_min[2] = 1.5; }},
      {"u_min[0]", [](SamplingOptions& o) { o.u_min[0] = -std::numeric_limits<double>::infinity(); }},
      {"u_max[1]", [](SamplingOptions& o) { o.u_max[1] = std::numeric_limits<double>::quiet_NaN(); }},
      {"f_min", [](SamplingOptions& o) { o.f_min = std::numeric_limits<double>::infinity(); }},
      {"offset_decay", [](SamplingOptions& o) { o.offset_decay = 1.01; }},
      {"offset_decay", [](SamplingOptions& o) { o.offset_decay = -0.5; }},
      {"zero_mean_fraction", [](SamplingOptions& o) { o.zero_mean_fraction = 1.5; }},
      {"zero_mean_fraction",
       [](SamplingOptions& o) { o.zero_mean_fraction = std::numeric_limits<double>::quiet_NaN(); }},
      {"primitive_fraction", [](SamplingOptions& o) { o.primitive_fraction = -0.1; }},
      {"primitive_below_speed", [](SamplingOptions& o) { o.primitive_below_speed = -1.0; }},
      {"primitive_fraction", [](SamplingOptions& o) { o.primitive_fraction = 0.95; }},  // + zero_mean 0.1 > 1
      {"primitives[1]", [](SamplingOptions& o) { o.primitives = {{0.0, 0.0, 0.0}, {0.5, 0.0}}; }},
      {"primitives[0][2]", [](SamplingOptions& o) { o.primitives = {{0.5, 0.0, -1.5}}; }},
      {"primitives[0][0]", [](SamplingOptions& o) { o.primitives = {{std::numeric_limits<double>::quiet_NaN(), 0.0, 0.0}}; }},
      {"dt", [](SamplingOptions& o) { o.dt = 0.0; }},
      {"dt", [](SamplingOptions& o) { o.dt = -0.02; }},
  };
  for (const Case& c : cases) {
    SamplingOptions o;
    c.mutate(o);
    error.clear();
    EXPECT_FALSE(o.IsValid(&error)) << c.field;
    EXPECT_NE(error.find(c.field), std::string::npos) << c.field << ": " << error;
    EXPECT_FALSE(o.IsValid(nullptr));
    try {
      ControlSampler s(o);
      ADD_FAILURE() << "no throw for " << c.field;
    } catch (const std::invalid_argument& ex) {
      EXPECT_EQ(std::string(ex.what()), error);
    }
  }
  // Edge values that are valid.
  SamplingOptions edge;
  edge.std_dev = {0.0, 0.0, 0.0};
  edge.exponent = {0.0, 0.0, 0.0};
  edge.u_min = edge.u_max = {0.5, 0.5, 0.5};
  edge.offset_decay = 0.0;
  edge.zero_mean_fraction = 1.0;
  edge.f_min = -3.0;
  EXPECT_TRUE(edge.IsValid(&error)) << error;

  ControlSampler s{SamplingOptions{}};
  const int T = 8, N = 4;
  const std::vector<float> nominal = Nominal(T);
  std::vector<float> out(static_cast<std::size_t>(N) * T * 3);
  EXPECT_NO_THROW(s.Sample(nominal, N, T, 1, 1, out));
  EXPECT_THROW(s.Sample(std::span<const float>(nominal).first(3 * T - 1), N, T, 1, 1, out), std::invalid_argument);
  EXPECT_THROW(s.Sample(nominal, N, T, 1, 1, std::span<float>(out).first(out.size() - 1)), std::invalid_argument);
  EXPECT_THROW(s.Sample(nominal, N + 1, T, 1, 1, out), std::invalid_argument);
  EXPECT_THROW(s.Sample(nominal, 0, T, 1, 1, std::span<float>()), std::invalid_argument);
  EXPECT_THROW(s.Sample(std::span<const float>(), N, 0, 1, 1, std::span<float>()), std::invalid_argument);
  EXPECT_THROW(s.Sample(nominal, N, T, 1, 1, out, 0), std::invalid_argument);
  try {
    s.Sample(nominal, N, T + 1, 1, 1, out);
    ADD_FAILURE() << "no throw";
  } catch (const std::invalid_argument& ex) {
    EXPECT_NE(std::string(ex.what()).find("nominal"), std::string::npos) << ex.what();
  }
  std::vector<double> e(T);
  EXPECT_THROW(s.UnitNoise(3, T, 1, e), std::invalid_argument);
  EXPECT_THROW(s.UnitNoise(-1, T, 1, e), std::invalid_argument);
  EXPECT_THROW(s.UnitNoise(0, T + 1, 1, e), std::invalid_argument);
}

TEST(ControlSampler, MovedSamplerKeepsWorking) {
  SamplingOptions o;
  ControlSampler a(o);
  const int T = 12, N = 20;
  const std::vector<float> nominal = Nominal(T);
  const std::vector<float> before = SampleBatch(a, nominal, N, T, 3, 3, 2);
  ControlSampler b(std::move(a));
  EXPECT_EQ(SampleBatch(b, nominal, N, T, 3, 3, 1), before);
  ControlSampler c{SamplingOptions{}};
  c = std::move(b);
  EXPECT_EQ(SampleBatch(c, nominal, N, T, 3, 3, 3), before);
}

}  // namespace
}  // namespace beliefdrive::control
