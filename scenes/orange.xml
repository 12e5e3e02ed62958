<!-- The orange: a sphere with a dimpled peel (seeded procedural oil-gland pits, a dimple at the
     stem end on +y), orange albedo with a glossy lobe, lit by a point light that
     the light-angle option rotates about the stem axis. -->
<scene version="3.0.0">
    <integrator type="direct"/>
    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world"><lookat origin="0, 0.6, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
        <film type="hdrfilm"><integer name="width" value="256"/><integer name="height" value="256"/>
            <rfilter type="box"/></film>
    </sensor>
    <shape type="sphere">
        <transform name="to_world"><matrix value="0 -1 0 0  0 0 1 0  -1 0 0 0  0 0 0 1"/></transform>
        <bsdf type="bumpfit">
            <string name="procedural" value="orange(height=128, width=256, seed=0)"/>
            <float name="scale" value="0.006"/>
            <float name="radius" value="1"/>
            <string name="normal_model" value="tangent"/>
            <string name="scheme" value="bicubic"/>
            <rgb name="albedo" value="0.85, 0.38, 0.06"/>
            <float name="ks" value="0.25"/>
            <float name="shininess" value="50"/>
        </bsdf>
    </shape>
    <emitter type="point">
        <point name="position" value="2.5, 1.5, 3.0"/>
        <rgb name="intensity" value="20, 20, 20"/>
    </emitter>
</scene>
