// The terminal cost's lattice (paper section "Cost Function Design": "CostToGo is computed as an
// optimal cost to the waypoint based on a lattice planner using Dijkstra's").
//
// Lattice: nodes at the centres of blocks of `stride` x `stride` map cells (stride = round(
// lattice_resolution / map resolution), at least 1), 8-connected (4-connected if
// eight_connected = false). A node's traversal cost per metre is
//     c = 1 + risk_weight * risk + slope_weight * slope + (unknown ? unknown_cost : 0),
// with slope the steepest ground in its block [rad] (acos of the `normal_vectors_z` layer; 0 where
// the layer is absent or NaN), risk the largest `risk` value in its block (0 where the layer is absent; NaN and negative
// values count as 0, so c >= 1), unknown when every cell of its block is unknown (NaN in the
// `lethal` layer, or in `elevation` when the map has no `lethal` layer), and the node blocked when
// any cell of the block has lethal > 0 or, with max_slope > 0, a slope above max_slope (a ditch
// wall or a bank the vehicle cannot take: without it the lattice leads straight through a ditch). Blocks at the map's -x/-y edges may be partial (they hold
// the cells that exist; their centres still follow the formula below). An edge from node a to
// node b costs |a - b| (c_a + c_b) / 2 [m-equivalent]; edges into or out of a blocked node do not
// exist, and a diagonal edge also needs both of the nodes it cuts past to be unblocked (no cutting
// past a blocked node's corner, hence none between two diagonally touching blocked nodes).
//
// The goal: Dijkstra runs from the goal node (the node whose block holds the goal's cell, V = 0)
// when the goal is on the map; if that node is blocked, from the unblocked node(s) whose centres
// are nearest to the goal, each starting at that straight-line distance. When the goal is outside
// the map, Dijkstra runs from every unblocked border node, each starting at its straight-line
// distance to the goal (the unknown world beyond the map costs its length). The result V(node) is
// the cost from the node to the goal; blocked and unreachable nodes hold +infinity.
//
// Query At(x, y): bilinear interpolation of V between the four surrounding node centres where all
// four are finite, otherwise V of the nearest node; outside the lattice (the rectangle spanned by
// the node centres, so also within half a spacing of the map border), V of the nearest border node
// plus the straight-line distance to it (+infinity if that node's V is). +infinity inside a blocked
// node's block (the block's cells on the map), and for non-finite x, y.
//
// Heading: V says where to go, not which way to face. Gradient(x, y) is grad V [m-equivalent per
// m, map frame]: per node the central difference of V over its two neighbours along each axis
// (one-sided where a neighbour is not finite, 0 where neither is), interpolated like At; outside
// the lattice the gradient of the straight-line distance to the nearest border node. The heading
// term HeadingCost(x, y, yaw) = heading_weight * min(|g|, 1) * max(0, cos(heading_tolerance) -
// cos(yaw - descent)), descent the direction of -g, in [0, (1 + cos tolerance) heading_weight]:
// about the extra path a vehicle facing away from the descent needs to turn onto it. Headings
// within heading_tolerance of the descent cost nothing: the 8-connected lattice's descent is
// itself only good to ~22.5 degrees, and a term at small angles only pulls the plan's end pose
// around on a winding course.
// Without it, a vehicle standing still facing away from the route pays nothing for its heading,
// and from standstill no plan within the horizon gains enough V to pay for the turn (the row-end
// and hairpin stalls, docs/closed-loop.md). The min(|g|, 1) fades the term where V is flat.
#pragma once

#include <limits>
#include <span>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "beliefdrive/terrain/grid_map.h"

namespace beliefdrive::control {

struct CostToGoOptions {
  double lattice_resolution = 1.0;  ///< [m] node spacing (rounded to a whole number of map cells)
  double risk_weight = 4.0;         ///< [-] extra cost per metre per unit of `risk`
  double unknown_cost = 2.0;        ///< [-] extra cost per metre through unknown space
  double slope_weight = 0.0;        ///< [1/rad] extra cost per metre per radian of the block's steepest slope
  double max_slope = 0.0;           ///< [rad] blocks steeper than this are impassable; 0: no limit
  double heading_weight = 0.0;      ///< [m-equivalent] HeadingCost's scale (file comment); 0: off
  double heading_tolerance = 0.0;   ///< [rad] in [0, pi): headings this close to the descent cost nothing
  bool eight_connected = true;

  /// False with a reason naming the field unless lattice_resolution > 0, risk_weight >= 0,
  /// unknown_cost >= 0, slope_weight >= 0, heading_weight >= 0, 0 <= heading_tolerance < pi and
  /// 0 <= max_slope <= pi/2, all finite.
  bool IsValid(std::string* error) const;
};

class CostToGo {
 public:
  /// Replaces any previous lattice; on a throw the previous one is kept.
  /// @throws std::invalid_argument for invalid options, a non-finite goal, or a map with neither a
  ///         `lethal` nor an `elevation` layer; std::logic_error if a layer was resized.
  void Build(const terrain::GridMap& map, const Eigen::Vector2d& goal, const CostToGoOptions& options);

  bool built() const { return !values_.empty(); }
  /// Cost from (x, y) [m, map frame] to the goal; see the file comment. Never throws; +infinity
  /// before Build.
  float At(double x, double y) const noexcept;
  /// grad V at (x, y) (file comment); (0, 0) before Build and for non-finite x, y.
  Eigen::Vector2f Gradient(double x, double y) const noexcept;
  /// The heading term for a vehicle at (x, y) facing yaw [rad] (file comment), in [0, 2 heading_weight];
  /// 0 before Build, with heading_weight 0, and for non-finite input.
  float HeadingCost(double x, double y, double yaw) const noexcept;

  /// Lattice geometry and values (column-major like the grid map: node (a, b) at a + b * nodes_x,
  /// a towards -x, b towards -y; node centre = top - (index + 0.5) * node spacing).
  int nodes_x() const { return nodes_x_; }
  int nodes_y() const { return nodes_y_; }
  double spacing() const { return spacing_; }  ///< [m]
  std::span<const float> values() const { return values_; }
  bool Blocked(int a, int b) const { return blocked_[static_cast<std::size_t>(a + b * nodes_x_)] != 0; }
  /// Traversal cost per metre c of a node (file comment).
  float NodeCost(int a, int b) const { return node_cost_[static_cast<std::size_t>(a + b * nodes_x_)]; }
  const Eigen::Vector2d& goal() const { return goal_; }
  double heading_weight() const { return heading_weight_; }  ///< of the last Build

 private:
  /// Where a point falls (At's file comment): inside the node rectangle, the bilinear stencil
  /// (a0..a1, b0..b1, weights fu, fv; stencil_finite when all four V are) and the nearest node;
  /// outside it, the nearest border node (na, nb). u, v: continuous node coordinates.
  struct Cell {
    bool inside = false, stencil_finite = false;
    int a0 = 0, b0 = 0, a1 = 0, b1 = 0, na = 0, nb = 0;
    double fu = 0.0, fv = 0.0, u = 0.0, v = 0.0;
  };
  Cell Locate(double x, double y) const noexcept;

  std::vector<float> values_, node_cost_;
  std::vector<float> grad_x_, grad_y_;  ///< per node, dV/dx and dV/dy [m-equivalent / m]
  double heading_weight_ = 0.0, heading_cos_tolerance_ = 1.0;
  std::vector<unsigned char> blocked_;
  int nodes_x_ = 0, nodes_y_ = 0;
  double spacing_ = 1.0, top_x_ = 0.0, top_y_ = 0.0;  // [m]; top = map centre + length / 2
  Eigen::Vector2d goal_{0.0, 0.0};
};

}  // namespace beliefdrive::control
