<?xml version="1.0" encoding="UTF-8"?>
<!-- A small hand-written OpenStreetMap extract (invented streets near 52.52 N, 13.40 E):
     Hauptstrasse (two-way, one lane per direction) runs west to east and meets
     Querweg at right angles (node 3, x = 50 m, unregulated in OSM: a priority junction),
     Schraegweg at 60 degrees (node 4) and Ampelstrasse at a traffic signal (node 5).
     Written by hand, not exported: edit it directly; netconvert imports it (osm.netccfg). -->
<osm version="0.6" generator="hand">
  <bounds minlat="52.5177542" minlon="13.3948329" maxlat="52.5222458" maxlon="13.4103342"/>
  <node id="1" version="1" visible="true" lat="52.5200000" lon="13.3955711"/>
  <node id="2" version="1" visible="true" lat="52.5200359" lon="13.3977855"/>
  <node id="3" version="1" visible="true" lat="52.5200000" lon="13.4007382"/>
  <node id="4" version="1" visible="true" lat="52.5200000" lon="13.4022145"/>
  <node id="5" version="1" visible="true" lat="52.5200000" lon="13.4059052">
    <tag k="highway" v="traffic_signals"/>
  </node>
  <node id="13" version="1" visible="true" lat="52.5200000" lon="13.4095960"/>
  <node id="6" version="1" visible="true" lat="52.5182034" lon="13.4007382"/>
  <node id="7" version="1" visible="true" lat="52.5217966" lon="13.4007382"/>
  <node id="8" version="1" visible="true" lat="52.5182034" lon="13.4005098"/>
  <node id="9" version="1" visible="true" lat="52.5217966" lon="13.4039192"/>
  <node id="10" version="1" visible="true" lat="52.5182034" lon="13.4059052"/>
  <node id="11" version="1" visible="true" lat="52.5217966" lon="13.4059052"/>
  <way id="100" version="1" visible="true">
    <nd ref="1"/>
    <nd ref="2"/>
    <nd ref="3"/>
    <nd ref="4"/>
    <nd ref="5"/>
    <nd ref="13"/>
    <tag k="highway" v="secondary"/>
    <tag k="name" v="Hauptstrasse"/>
    <tag k="lanes" v="2"/>
    <tag k="maxspeed" v="50"/>
  </way>
  <way id="200" version="1" visible="true">
    <nd ref="6"/>
    <nd ref="3"/>
    <nd ref="7"/>
    <tag k="highway" v="residential"/>
    <tag k="name" v="Querweg"/>
    <tag k="maxspeed" v="30"/>
  </way>
  <way id="300" version="1" visible="true">
    <nd ref="8"/>
    <nd ref="4"/>
    <nd ref="9"/>
    <tag k="highway" v="residential"/>
    <tag k="name" v="Schraegweg"/>
    <tag k="maxspeed" v="50"/>
  </way>
  <way id="400" version="1" visible="true">
    <nd ref="10"/>
    <nd ref="5"/>
    <nd ref="11"/>
    <tag k="highway" v="tertiary"/>
    <tag k="name" v="Ampelstrasse"/>
    <tag k="maxspeed" v="50"/>
  </way>
</osm>
